"""The demo's settings, its errors, constants and the report it returns."""

from __future__ import annotations

import dataclasses
import pathlib
import shutil

from relformer_ros.bags.evaluation import EvalReport
from relformer_ros.bags.synthetic import SyntheticBags
from relformer_ros.bags.trajectory_metrics import TrajectoryMetrics
from relformer_ros.bags.uncertainty import UncertaintyMetrics
from relformer_ros.data.synthetic.generate import RenderConfig

DEMO_SEED = 9001


"""A room no model saw: training uses seeds 1000-1039, validation 3000-3003, tests 2000-2007."""


SEEN_SEEDS = (range(1000, 1040), range(3000, 3004))


"""Seeds of the shipped model's training and validation scenes."""


POSE_TOPIC = "/pose"


COVARIANCE_TOPIC = "/pose_with_covariance"


INFO_TOPIC = "/localization_info"


METHOD_ROWS = ("absolute", "relative", "relformer", "not localized", "not processed")


"""How a query frame ended, as counted from localization_info (not processed: no report, the
frame was dropped while the node was busy or never arrived)."""


DEPTH_ENCODING = "16UC1"


"""The depth pass sends millimetres, as RGB-D camera drivers do."""


SERVICE_TIMEOUT_S = 30.0


INTRINSICS_TIMEOUT_S = 10.0


DIAGNOSTICS_WAIT_S = 2.5


"""After the replay, how long to wait for the node's next /diagnostics (it sends them at 1 Hz)."""


NODE_ROW = "relformer_localizer (/pose)"


DEPTH_ROW = "relformer_localizer, depth anchors (/pose)"


class DemoError(RuntimeError):
    """The demo cannot go on; the message says what failed and where to look."""


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """What the demo renders and how it runs the node.

    Attributes:
        out: cache and output folder: ``scene-<seed>/`` (bags, reused) and ``run/`` (this run's
            outputs, replaced each run).
        render: the synthetic room; the last ``test_sequences`` sequences are the query pass.
        seed: scene seed (keep it outside the training, validation and test seeds).
        anchor_every: every n-th mapping frame becomes an anchor.
        model_path: checkpoint for the node (None: the shipped model).
        threads: the node's torch threads (the baseline here uses one).
        top_k: anchors the node fuses per frame.
        rate: replay speed factor (1: the recorded rate, like a live camera).
        depth_pass: also run the query pass against the same anchors with depth images.
        domain_id: ROS_DOMAIN_ID of the private graph (None: a random one).
        start_timeout_s: how long the node may take to offer its services.
    """

    out: pathlib.Path
    render: RenderConfig
    seed: int = DEMO_SEED
    anchor_every: int = 5
    model_path: pathlib.Path | None = None
    threads: int = 1
    top_k: int = 3
    rate: float = 1.0
    depth_pass: bool = True
    domain_id: int | None = None
    start_timeout_s: float = 120.0

    def __post_init__(self) -> None:
        if self.anchor_every < 1:
            raise ValueError(f"anchor_every must be >= 1, got {self.anchor_every}")
        if not self.rate > 0:
            raise ValueError(f"rate must be > 0, got {self.rate}")


@dataclasses.dataclass(frozen=True)
class Scored:
    """One row of the demo's table: poses of one method scored against ground truth.

    methods: for a node pass, the query frames per ``METHOD_ROWS`` entry; counters: the node's
    frame counters (``frames_*`` of /diagnostics) during the pass; uncertainty: its
    pose_with_covariance covariances scored against the errors (``bags.uncertainty``), all
    poses and per method.
    """

    name: str
    metrics: TrajectoryMetrics
    tum: pathlib.Path | None = None
    methods: dict[str, int] | None = None
    counters: dict[str, int] | None = None
    uncertainty: dict[str, UncertaintyMetrics] | None = None


@dataclasses.dataclass(frozen=True)
class DemoReport:
    """What ``run_demo`` did and measured (``rows[0]`` is the node; then the node with depth
    anchors, when the depth pass ran; the last is the nearest-anchor baseline)."""

    config: DemoConfig
    model_path: pathlib.Path
    mapping_bag: pathlib.Path
    query_bag: pathlib.Path
    reused_bags: bool
    num_anchors: int
    num_query_frames: int
    evaluation: EvalReport
    rows: tuple[Scored, ...]
    diagnostics: dict[str, str]
    node_exit_code: int
    node_log: pathlib.Path
    anchor_file: pathlib.Path
    seconds: dict[str, float]


@dataclasses.dataclass(frozen=True)
class Scene:
    """The room's bags and its query pass."""

    bags: SyntheticBags
    query_segments: list
    num_query: int


@dataclasses.dataclass(frozen=True)
class RunFiles:
    """What one run writes, under ``data_cache/demo/run/``."""

    dir: pathlib.Path

    @classmethod
    def fresh(cls, path: pathlib.Path) -> RunFiles:
        shutil.rmtree(path, ignore_errors=True)
        path.mkdir(parents=True)
        return cls(path)

    @property
    def anchor_file(self) -> pathlib.Path:
        return self.dir / "anchors.pt"

    @property
    def estimate_bag(self) -> pathlib.Path:
        return self.dir / "estimate_bag"

    @property
    def node_log(self) -> pathlib.Path:
        return self.dir / "node.log"
