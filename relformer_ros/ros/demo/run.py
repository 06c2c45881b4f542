"""``run_demo``: render the room -> start the node -> anchors -> query passes -> SIGINT -> score."""

from __future__ import annotations

import contextlib
import logging
import pathlib
import time

from tqdm import tqdm

from relformer_ros.bags import layout
from relformer_ros.bags.from_seven_scenes import ConvertOptions
from relformer_ros.bags.synthetic import cached_synthetic_bags
from relformer_ros.bags.trajectory import read_segments
from relformer_ros.fastdds_profile import large_images_env
from relformer_ros.ros.demo.client import DemoClient, ros_graph
from relformer_ros.ros.demo.config import (
    DEPTH_ENCODING,
    DEPTH_ROW,
    NODE_ROW,
    SEEN_SEEDS,
    DemoConfig,
    DemoError,
    DemoReport,
    RunFiles,
    Scene,
)
from relformer_ros.ros.demo.passes import (
    add_anchors,
    clear_anchors,
    diagnostic_counters,
    query_pass,
    read_mapping_pass,
    render_depth,
    save_anchors,
    send_camera_info,
)
from relformer_ros.ros.demo.score import score_passes
from relformer_ros.ros.localizer_process import (
    LocalizerProcess,
    NodeProcessError,
    private_ros_env,
)
from relformer_ros.weights import default_model_path

logger = logging.getLogger(__name__)


def run_demo(cfg: DemoConfig) -> DemoReport:
    """Run the whole demo (module docstring); raises ``DemoError`` or ``NodeProcessError``.

    The stages: render the room as bags -> start the node -> add the mapping pass's anchors ->
    replay the query pass (and, with depth, again) -> stop the node with SIGINT -> score.
    """
    seconds: dict[str, float] = {}
    t0 = time.monotonic()
    model_path = pathlib.Path(cfg.model_path or default_model_path()).resolve()
    if not model_path.is_file():
        raise DemoError(f"no model at {model_path} (the shipped one or --model)")
    scene = render_scene_bags(cfg)
    seconds["scene"] = time.monotonic() - t0
    run = RunFiles.fresh(pathlib.Path(cfg.out) / "run")
    # the demo's own process publishes the images: it carries the large-images profile
    env = large_images_env(private_ros_env(cfg.domain_id, log_dir=run.dir / "ros_log"))
    with ros_graph(env):
        node = _start_node(cfg, model_path, run, env)
        anchor_ids, passes, exit_code = _drive_node(cfg, scene, run, node, seconds)
    _check_node_result(node, exit_code, passes, scene.num_query, run.node_log)
    t = time.monotonic()
    evaluation, rows = score_passes(cfg, model_path, scene, run, passes)
    seconds["scoring"] = time.monotonic() - t
    seconds["total"] = time.monotonic() - t0
    return DemoReport(
        config=cfg,
        model_path=model_path,
        mapping_bag=scene.bags.mapping,
        query_bag=scene.bags.query,
        reused_bags=scene.bags.reused,
        num_anchors=len(anchor_ids),
        num_query_frames=scene.num_query,
        evaluation=evaluation,
        rows=tuple(rows),
        diagnostics=passes[0].diagnostics,
        node_exit_code=exit_code,
        node_log=run.node_log,
        anchor_file=run.anchor_file,
        seconds=seconds,
    )


def render_scene_bags(cfg: DemoConfig) -> Scene:
    """1. The room as a mapping and a query bag (rendered once, then reused from the cache)."""
    if any(cfg.seed in seen for seen in SEEN_SEEDS):
        logger.warning("seed %d is a training/validation scene: the room is not unseen", cfg.seed)
    r = cfg.render
    total = r.num_sequences * r.frames_per_sequence
    scene_dir = pathlib.Path(cfg.out) / f"scene-{cfg.seed}"
    logger.info(
        "scene: synthetic room %d, %dx%d, %d mapping + %d query sequence(s) of %d frames, in %s",
        cfg.seed, r.width, r.height, r.num_sequences - r.test_sequences, r.test_sequences,
        r.frames_per_sequence, scene_dir,
    )  # fmt: skip
    # stamps at the rate the trajectory was sampled, so the replay moves the camera at its speed
    options = ConvertOptions(rate_hz=r.trajectory.fps, progress=True)
    bar = tqdm(total=total, desc="render", unit="frame", delay=0.5)

    def rendered() -> None:
        bar.update(1)
        if bar.n >= total:
            bar.close()  # before the bag writer's own bars

    try:
        bags = cached_synthetic_bags(r, cfg.seed, scene_dir, options, on_frame=rendered)
    finally:
        bar.close()
    segments = [s for s in read_segments(bags.query) if s.role == "query"]
    return Scene(bags, segments, sum(s.count for s in segments))


def _start_node(cfg: DemoConfig, model_path: pathlib.Path, run: RunFiles, env) -> LocalizerProcess:
    """2. ``relformer_localizer`` as a process of its own, with the demo's parameters."""
    params = {
        "model_path": str(model_path),
        "threads": cfg.threads,
        "top_k": cfg.top_k,
        "map_frame": layout.MAP_FRAME,
        "camera_frame": layout.CAMERA_FRAME,
        # replayed frames carry their recording's stamps, not the node clock's time
        "max_image_age_s": 0.0,
        "max_future_s": 0.0,
        # save_anchors requests may name files of this folder only
        "anchor_directory": str(run.dir),
    }
    remaps = {"image": layout.IMAGE_TOPIC, "camera_info": layout.CAMERA_INFO_TOPIC}
    logger.info(
        "starting relformer_localizer (ROS_DOMAIN_ID=%s, localhost only; log %s)",
        env["ROS_DOMAIN_ID"],
        run.node_log,
    )
    return LocalizerProcess(params, remaps, env, run.node_log)


def _drive_node(cfg: DemoConfig, scene: Scene, run: RunFiles, node, seconds):
    """Wait for the node, 3. add the anchors, 4. replay the query pass (5. with depth anchors
    too), 6. stop the node with SIGINT: (anchor ids, passes, its exit code). The node is stopped
    whatever fails."""
    client = None
    try:
        t = time.monotonic()
        client = DemoClient(layout.CAMERA_INFO_TOPIC)
        node.wait_for(client.services_ready, cfg.start_timeout_s, "waiting for the node's services")
        seconds["node start"] = time.monotonic() - t
        logger.info("the node is up after %.1f s (pid %d)", seconds["node start"], node.pid)
        t = time.monotonic()
        mapping, anchor_ids = _mapping_anchors(cfg, scene, client, node, run)
        seconds["anchors"] = time.monotonic() - t
        t = time.monotonic()
        first = query_pass(
            cfg, client, node, NODE_ROW, scene.bags.query, run.estimate_bag, scene.num_query, {}
        )
        passes = [first]
        seconds["replay"] = time.monotonic() - t
        if cfg.depth_pass:
            passes.append(_depth_pass(cfg, scene, client, node, run, mapping, first, seconds))
    except BaseException:
        if client is not None:
            client.close()
        with contextlib.suppress(NodeProcessError):
            node.stop()
        raise
    client.close()
    logger.info("stopping the node with SIGINT")
    return anchor_ids, passes, node.stop()


def _mapping_anchors(cfg, scene: Scene, client, node, run: RunFiles):
    """3. Every ``anchor_every``-th mapping frame through ``add_anchor``, then saved: (the
    mapping pass, the anchor ids)."""
    mapping = read_mapping_pass(scene.bags.mapping, cfg.anchor_every)
    if not mapping.frames:
        raise DemoError(f"{scene.bags.mapping}: no mapping frame with a ground-truth pose")
    send_camera_info(client, node, mapping)
    logger.info(
        "adding %d anchors (1 in %d mapping frames) through add_anchor",
        len(mapping.frames),
        cfg.anchor_every,
    )
    anchor_ids = add_anchors(client, node, mapping)
    save_anchors(client, run.anchor_file)
    return mapping, anchor_ids


def _depth_pass(cfg, scene: Scene, client, node, run: RunFiles, mapping, first, seconds):
    """5. ``clear_anchors``, the same anchors with depth images, the query pass again."""
    t = time.monotonic()
    logger.info(
        "depth pass: clear_anchors, then the %d anchors again with depth images "
        "(%s, rendered at their ground-truth poses)",
        len(mapping.frames),
        DEPTH_ENCODING,
    )
    depths = render_depth(cfg.render, cfg.seed, mapping)
    clear_anchors(client)
    add_anchors(client, node, mapping, depths)
    seconds["depth anchors"] = time.monotonic() - t
    t = time.monotonic()
    bag = run.dir / "estimate_depth_bag"
    before = diagnostic_counters(first.diagnostics)
    depth = query_pass(cfg, client, node, DEPTH_ROW, scene.bags.query, bag, scene.num_query,
                        before)  # fmt: skip
    seconds["depth replay"] = time.monotonic() - t
    return depth


def _check_node_result(node, exit_code: int, passes, num_query: int, node_log) -> None:
    """The node must have exited 0 after SIGINT and published poses in every pass."""
    if exit_code != 0:
        raise NodeProcessError(
            f"the node exited with code {exit_code} after SIGINT (expected 0); the end of its "
            f"log ({node_log}):\n{node.log_tail()}"
        )
    for p in passes:
        if p.num_poses == 0:
            raise DemoError(
                f"the node published no pose for the {num_query} query frames ({p.name}; its "
                f"diagnostics: {p.diagnostics or 'none received'}); the end of its log "
                f"({node_log}):\n{node.log_tail()}"
            )
