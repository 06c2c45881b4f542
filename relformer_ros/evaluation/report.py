"""Paper-style Markdown tables and a JSON dump of per-scene, per-method error summaries."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from typing import Any

from relformer_ros.evaluation.metrics import ErrorSummary, average_of_medians

Results = Mapping[str, Mapping[str, ErrorSummary]]
"""method -> scene -> summary."""


def _scenes(results: Results, scenes: Sequence[str] | None) -> list[str]:
    if scenes is not None:
        return list(scenes)
    seen: dict[str, None] = {}
    for per_scene in results.values():
        seen.update(dict.fromkeys(per_scene))
    return list(seen)


def _cell(pos: float, rot: float) -> str:
    return f"{pos:.2f}/{rot:.2f}"


def median_table(results: Results, scenes: Sequence[str] | None = None) -> str:
    """Rows: methods; columns: scenes and 'Avg.'; cells 'median metres/median degrees'.

    The shape of the paper's Tables 1, 2 and 7/8. A method missing a scene shows '--' there
    and its average is taken over the scenes it has.
    """
    cols = _scenes(results, scenes)
    lines = [
        "| Method | " + " | ".join(cols) + " | Avg. |",
        "|---|" + "---|" * (len(cols) + 1),
    ]
    for method, per_scene in results.items():
        cells = [
            _cell(per_scene[c].median_position_m, per_scene[c].median_rotation_deg)
            if c in per_scene
            else "--"
            for c in cols
        ]
        avg = _cell(*average_of_medians(per_scene)) if per_scene else "--"
        lines.append(f"| {method} | " + " | ".join(cells) + f" | {avg} |")
    return "\n".join(lines)


def threshold_table(results: Results) -> str:
    """Rows: methods; columns: share of queries within each threshold, pooled over scenes."""
    keys: dict[str, None] = {}
    for per_scene in results.values():
        for s in per_scene.values():
            keys.update(dict.fromkeys(s.within))
    cols = list(keys)
    lines = [
        "| Method | queries | " + " | ".join(k.replace("_", " / ") for k in cols) + " |",
        "|---|---|" + "---|" * len(cols),
    ]
    for method, per_scene in results.items():
        n = sum(s.count for s in per_scene.values())
        shares = []
        for k in cols:
            hit = sum(s.within.get(k, 0.0) * s.count for s in per_scene.values())
            shares.append(f"{100.0 * hit / n:.1f}%" if n else "--")
        lines.append(f"| {method} | {n} | " + " | ".join(shares) + " |")
    return "\n".join(lines)


def results_to_dict(results: Results) -> dict[str, Any]:
    """JSON-ready nested dict with per-scene summaries and the average of medians per method."""
    out: dict[str, Any] = {}
    for method, per_scene in results.items():
        pos, rot = average_of_medians(per_scene)
        out[method] = {
            "scenes": {scene: dataclasses.asdict(s) for scene, s in per_scene.items()},
            "average_of_medians": {"position_m": pos, "rotation_deg": rot},
        }
    return out


def results_to_json(results: Results, extra: Mapping[str, Any] | None = None) -> str:
    """Serialize ``results`` (and optional run metadata under 'meta') as indented JSON."""
    payload: dict[str, Any] = {"results": results_to_dict(results)}
    if extra:
        payload["meta"] = dict(extra)
    return json.dumps(payload, indent=2, sort_keys=False)


def results_from_json(text: str) -> tuple[dict[str, dict[str, ErrorSummary]], dict[str, Any]]:
    """(results, meta) back from ``results_to_json`` output; the averages are recomputed."""
    payload = json.loads(text)
    results = {
        method: {scene: ErrorSummary(**s) for scene, s in entry["scenes"].items()}
        for method, entry in payload["results"].items()
    }
    return results, dict(payload.get("meta", {}))
