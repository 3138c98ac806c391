"""Running a SLAM over a sensor stream, and what ``dashkb map`` writes.

The package has two SLAMs, fed one message at a time with the same estimate interface
(``add``, ``best_pose``, ``best_grid``, ``best_crop``, ``best_trajectory``, ``processed``,
``scans``, ``slam_s``, ``warnings``): the Rao-Blackwellized particle filter of GMapping
(:class:`~dashkb.perception.rbpf.RbpfSlam`, :class:`~dashkb.perception.rbpf.SlamConfig`,
re-exported here) and the graph SLAM on GTSAM (:class:`~dashkb.perception.pose_graph.GraphSlam`).
:func:`make_slam` makes the one a configuration describes, :func:`default_slam_config` is what
``dashkb map --slam METHOD`` runs with no preset, and :func:`run_slam` runs a SLAM, or any
ready map source with that interface (the known-pose mapper of
:mod:`~dashkb.perception.poses`), over a whole stream into a :class:`SlamResult`.
:func:`match_scan` is the RBPF's matcher on its own; :func:`slam_summary`,
:func:`draw_slam_map` and :func:`write_slam_outputs` make the figures, the map files and the
trajectory of a run.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from dashkb.errors import FileFormatError, InvalidInputError
from dashkb.perception.occupancy import LogOddsGrid, log_odds_from_probability
from dashkb.perception.particle_maps import ParticleMaps
from dashkb.perception.rbpf import (
    RbpfSlam,
    SlamConfig,
    effective_sample_size,
    low_variance_resample,
    odometry_motion_decomposition,
    sample_motion_model_odometry,
    thinned_log_config,
)
from dashkb.perception.rbpf_kernels import ScanBeams, climb_beams
from dashkb.perception.sensors import LaserScan, Odometry, Pose2D, SensorStream, wrap_angle

__all__ = [
    "SlamConfig",
    "thinned_log_config",
    "SlamResult",
    "RbpfSlam",
    "run_slam",
    "make_slam",
    "default_slam_config",
    "sample_motion_model_odometry",
    "odometry_motion_decomposition",
    "low_variance_resample",
    "effective_sample_size",
    "match_scan",
    "slam_summary",
    "draw_slam_map",
    "write_slam_outputs",
]


@dataclass(frozen=True, eq=False)
class SlamResult:
    """What :func:`run_slam` returns.

    Attributes:
        timestamps: (K,) [s] of the processed scans.
        poses: (K, 3) [m, m, rad] the estimated robot poses at the processed scans (the best
            particle's trajectory, in the map frame = the odometry frame at the first scan).
        odometry: (K, 3) the odometry poses at the processed scans.
        reference: (K, 3) the reference poses at the processed scans, or None when the source
            has none (rows are NaN for scans without one).
        reference_path: (K,) [m] distance travelled along the reference trajectory (over
            every scan of the stream) up to each processed scan, or None.
        scan_indices: (K,) index of each processed scan among all scans of the stream.
        grid: the best particle's map.
        scans: number of scans read.
        processed: number of scans processed (matched and integrated).
        wall_s: wall time of the whole run [s] (reading the source included).
        slam_s: CPU time (of the process) spent in the filter [s].
        ms_per_scan: filter CPU time per processed scan [ms] (motion-only scans included in
            the time, not in the count).
        resamples: how many times the filter resampled.
        neff: (K,) effective sample size after each processed scan.
        config: the configuration used (a :class:`SlamConfig` or a
            :class:`~dashkb.perception.pose_graph.GraphSlamConfig`).
        stats: further counts (tiles, copies, matcher evaluations; loop closures).
        warnings: ``{"scan": int, "message": str}`` where the SLAM seemed lost (match scores
            collapsed, the effective sample size stayed low, a closure was rejected).
        method: ``"rbpf"``, ``"graph"``, or ``"poses"`` (the user's own poses, no SLAM).
    """

    timestamps: np.ndarray
    poses: np.ndarray
    odometry: np.ndarray
    reference: np.ndarray | None
    reference_path: np.ndarray | None
    scan_indices: np.ndarray
    grid: LogOddsGrid
    scans: int
    processed: int
    wall_s: float
    slam_s: float
    ms_per_scan: float
    resamples: int
    neff: np.ndarray
    config: SlamConfig
    stats: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    method: str = "rbpf"


def default_slam_config(method: str = "graph", **overrides):
    """The configuration ``dashkb map --slam METHOD`` runs with no preset: ``"graph"``, the
    :class:`~dashkb.perception.pose_graph.GraphSlamConfig` defaults; ``"rbpf"``,
    :func:`thinned_log_config` (every scan processed: right for thinned logs and dense ones
    alike, see the module docstring)."""
    from dashkb.perception.pose_graph import GraphSlamConfig

    if method == "graph":
        return GraphSlamConfig(**overrides)
    if method == "rbpf":
        return thinned_log_config(**overrides)
    raise InvalidInputError(f"method must be 'graph' or 'rbpf', got {method!r}")


def make_slam(config=None, rng: np.random.Generator | int | None = 0):
    """The SLAM a configuration describes: :class:`RbpfSlam` for a :class:`SlamConfig` (or
    None), :class:`~dashkb.perception.pose_graph.GraphSlam` for a
    :class:`~dashkb.perception.pose_graph.GraphSlamConfig`."""
    from dashkb.perception.pose_graph import GraphSlam, GraphSlamConfig

    if isinstance(config, GraphSlamConfig):
        return GraphSlam(config, rng)
    if config is not None and not isinstance(config, SlamConfig):
        raise InvalidInputError(f"config must be a SlamConfig or a GraphSlamConfig, got {type(config).__name__}")
    return RbpfSlam(config, rng)


def run_slam(stream: SensorStream, config=None, *,
             rng: np.random.Generator | int | None = 0, progress: bool = True,
             max_scans: int | None = None) -> SlamResult:
    """Run a SLAM over a whole stream: the RBPF, or the graph SLAM for a
    :class:`~dashkb.perception.pose_graph.GraphSlamConfig` (:func:`make_slam`), or a ready map
    source.

    Args:
        stream: the source (scans and odometry in time order). Reference poses of the scans
            are recorded for evaluation only; the filter never reads them.
        config: parameters (default GMapping's, :class:`SlamConfig()`), or a ready map source
            fed one message at a time with the SLAMs' estimate interface (``add``,
            ``best_trajectory``, ``best_grid``, ``stats``, ``scans``, ``processed``,
            ``slam_s``, ``neff``, ``resamples``, ``warnings``, ``method``, ``config``), e.g.
            the :class:`~dashkb.perception.poses.KnownPoseMapper` of
            :func:`~dashkb.perception.poses.map_with_poses`.
        rng: randomness (default seed 0, so runs repeat; unused with a ready source).
        progress: show a tqdm progress bar on stderr (scans read) when stderr is a terminal.
        max_scans: stop after this many scans.

    Returns:
        A :class:`SlamResult`.

    Raises:
        FileFormatError: the stream held no usable scan.
        InvalidInputError: a known-pose source: no scan lay within the poses' time span.
    """
    from dashkb.perception.io import progress_bar
    from dashkb.perception.occupancy import GridMapConfig

    if max_scans is not None and int(max_scans) < 1:
        raise InvalidInputError(f"max_scans must be >= 1, got {max_scans}")
    ready = config is not None and not isinstance(config, GridMapConfig)
    slam = config if ready else make_slam(config, rng)
    if ready and not all(hasattr(slam, a) for a in ("add", "best_trajectory", "best_grid", "stats")):
        raise InvalidInputError(f"config must be a SlamConfig, a GraphSlamConfig or a map source with add(), "
                                f"best_trajectory(), best_grid() and stats(); got {type(config).__name__}")
    t0 = time.perf_counter()
    total = stream.meta.get("scans") if isinstance(getattr(stream, "meta", None), dict) else None
    if max_scans is not None and isinstance(total, int):
        total = min(total, int(max_scans))
    bar = progress_bar(total, unit="scan", desc="slam", enabled=progress)
    ts, odo, ref, path_at, idxs, neffs = [], [], [], [], [], []
    path = 0.0
    prev_ref: Pose2D | None = None
    any_ref = False
    last_odom: Pose2D | None = None
    try:
        for msg in stream:
            if isinstance(msg, Odometry):
                slam.add(msg)
                last_odom = msg.pose
                continue
            if not isinstance(msg, LaserScan):
                continue
            if msg.reference_pose is not None:
                if prev_ref is not None:
                    path += math.hypot(msg.reference_pose.x - prev_ref.x, msg.reference_pose.y - prev_ref.y)
                prev_ref = msg.reference_pose
            index = slam.scans
            if slam.add(msg):
                ts.append(msg.timestamp)
                o = last_odom if last_odom is not None else Pose2D(0.0, 0.0, 0.0)
                odo.append(o.as_array())
                if msg.reference_pose is not None:
                    any_ref = True
                    ref.append(msg.reference_pose.as_array())
                else:
                    ref.append(np.full(3, np.nan))
                path_at.append(path)
                idxs.append(index)
                neffs.append(slam.neff)
                bar.set_postfix(processed=slam.processed, neff=f"{slam.neff:.1f}", refresh=False)
            bar.update(1)
            if max_scans is not None and slam.scans >= max_scans:
                break
    finally:
        bar.close()
    if slam.processed == 0:
        if hasattr(slam, "nothing_mapped"):  # the source says why (a known-pose mapper: the time spans)
            raise slam.nothing_mapped(stream)
        problems = len(getattr(stream, "problems", ()) or ())
        skipped = f" ({problems} malformed message{'s' * (problems != 1)} skipped)" if problems else ""
        raise FileFormatError(f"no laser scans to map: the source holds {slam.scans} usable scans{skipped}",
                              path=str(getattr(stream, "source", "") or "") or None)
    poses = slam.best_trajectory()
    neff_hist = np.array(neffs, float)
    t_map = time.process_time()
    grid = slam.best_grid()  # the graph rebuilds its map here: counted in the SLAM's time
    slam.slam_s += time.process_time() - t_map
    wall = time.perf_counter() - t0
    stats = slam.stats()
    k = len(ts)
    return SlamResult(
        timestamps=np.array(ts, float),
        poses=poses,
        odometry=np.array(odo, float).reshape(k, 3),
        reference=np.array(ref, float).reshape(k, 3) if any_ref else None,
        reference_path=np.array(path_at, float) if any_ref else None,
        scan_indices=np.array(idxs, np.int64),
        grid=grid,
        scans=slam.scans,
        processed=slam.processed,
        wall_s=wall,
        slam_s=slam.slam_s,
        ms_per_scan=1000.0 * slam.slam_s / max(slam.processed, 1),
        resamples=slam.resamples,
        neff=neff_hist,
        config=slam.config,
        stats=stats,
        warnings=list(slam.warnings),
        method=slam.method,
    )


def match_scan(grid: LogOddsGrid, scan: LaserScan, initial: Pose2D, config: SlamConfig | None = None
               ) -> tuple[Pose2D, float]:
    """Hill-climb the pose of one scan against a fixed grid from ``initial`` (the matcher of
    the filter, on its own). Returns ``(pose, score)``.
    """
    c = config or SlamConfig()
    if abs(grid.resolution - c.resolution) > 1e-12:
        c = replace(c, resolution=grid.resolution)
    pm = ParticleMaps(1, grid.resolution, tile=c.tile, model=c.sensor_model(),
                      occupied_log_odds=log_odds_from_probability(c.match_occupied_probability))
    pm.load_grid(grid)
    beams = ScanBeams(scan, c, c.sensor_model())
    res = grid.resolution
    ox, oy = pm.origin
    if len(beams.bx) == 0:
        return initial, 0.0
    x, y, th, score, _ = climb_beams(
        pm.tables[0], pm.bits, pm.shift, beams.bx, beams.by, beams.fx, beams.fy,
        (initial.x - ox) / res, (initial.y - oy) / res, initial.theta, c.match_linear_step / res,
        c.match_angular_step, int(c.match_refinements), int(c.kernel_size), bool(c.free_cell_check),
        res * res / (2 * c.match_sigma ** 2), res * res / (2 * c.likelihood_sigma ** 2), c.null_ll(),
        c.linear_odometry_reliability * res * res, c.angular_odometry_reliability)
    return Pose2D(x * res + ox, y * res + oy, th), float(score)


# -- outputs (what `dashkb map` writes) --------------------------------------------------------

def slam_summary(result: SlamResult, *, min_distance: float = 1.0, max_distance: float = 10.0) -> dict:
    """The figures of a run, as ``dashkb map --json`` writes them: ``method`` (``"rbpf"`` or
    ``"graph"``), ``scans``, ``processed``,
    ``wall_s``, ``ms_per_scan`` (filter CPU time per processed scan [ms]), ``ms_per_scan_wall``
    (wall time of the whole run per processed scan), ``particles``, ``resolution``,
    ``resamples``, ``stats``, ``warnings`` (``{"scan", "message"}``), and, when the source has reference poses, ``slam`` and
    ``odometry``: ``{"trans_err_m": {"mean", "std"}, "rot_err_deg": {"mean", "std"}, "pairs"}``
    (relative pose errors on pairs of processed scans 1 to 10 m apart along the reference
    path; :mod:`dashkb.perception.evaluation`)."""
    from dashkb.perception.evaluation import relative_pose_errors

    out = {
        "method": result.method,
        "scans": int(result.scans),
        "processed": int(result.processed),
        "wall_s": float(result.wall_s),
        "ms_per_scan": float(result.ms_per_scan),
        "ms_per_scan_wall": 1000.0 * float(result.wall_s) / max(int(result.processed), 1),
        "particles": int(result.config.particles) if hasattr(result.config, "particles") else None,
        "resolution": float(result.config.resolution),
        "resamples": int(result.resamples),
        "stats": dict(result.stats),
        "warnings": [dict(w) for w in result.warnings],
    }
    if result.reference is not None:
        kw = dict(min_distance=min_distance, max_distance=max_distance)
        out["slam"] = relative_pose_errors(result.poses, result.reference, result.reference_path, **kw).as_dict()
        out["odometry"] = relative_pose_errors(result.odometry, result.reference, result.reference_path, **kw).as_dict()
    return out


def _aligned_reference(result: SlamResult) -> np.ndarray | None:
    """The reference trajectory moved rigidly so that its first pose is the estimate's."""
    if result.reference is None or len(result.poses) == 0:
        return None
    ref = result.reference
    ok = np.flatnonzero(np.isfinite(ref).all(axis=1))
    if len(ok) == 0:
        return None
    k = ok[0]
    t = Pose2D(*result.poses[k]).compose(Pose2D(*ref[k]).inverse())
    out = np.full_like(ref, np.nan)
    out[ok, :2] = t.transform_points(ref[ok, :2])
    out[ok, 2] = wrap_angle(ref[ok, 2] + t.theta)
    return out


def draw_slam_map(result: SlamResult, path, *, dpi: int = 100) -> None:
    """Draw the best particle's map with the estimated trajectory (and the reference one,
    aligned at the first processed scan, where the source has it) as a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from dashkb.perception.io import atomic_write
    from dashkb.perception.occupancy import occupancy_map_from_log_odds

    grid = occupancy_map_from_log_odds(result.grid)
    rgb = np.full(grid.shape + (3,), 0.78)
    rgb[grid.cells == 0] = 1.0
    rgb[grid.cells == 1] = 0.0
    h, w = grid.shape
    scale = max(w, h) / 1200.0 if max(w, h) > 1200 else 1.0
    fig = Figure(figsize=(max(4.0, w / 100.0 / scale), max(4.0, h / 100.0 / scale)), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes([0.02, 0.02, 0.96, 0.96])
    if h and w:
        ax.imshow(rgb, origin="lower", extent=grid.extent, interpolation="nearest")
    ref = _aligned_reference(result)
    if ref is not None:
        ax.plot(ref[:, 0], ref[:, 1], "-", color="#3cb44b", lw=1.0, label="reference")
    if len(result.poses):
        ax.plot(result.poses[:, 0], result.poses[:, 1], "-", color="#e41a1c", lw=1.0, label="SLAM")
        ax.plot(result.poses[:1, 0], result.poses[:1, 1], "o", color="#e41a1c", ms=4)
    ax.set_aspect("equal")
    ax.set_axis_off()
    if ref is not None:
        ax.legend(loc="upper right", fontsize=8)
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=dpi))


def write_slam_outputs(result: SlamResult, out_dir, *, stem: str = "map") -> dict:
    """Write a run's map (ROS map_server pair ``<stem>.yaml`` + ``<stem>.pgm``), the PNG
    ``<stem>.png`` with the trajectory drawn, and the estimated trajectory
    ``trajectory.csv`` (``timestamp,x,y,theta``, one row per processed scan) into a folder.
    Returns the paths written."""
    from pathlib import Path

    from dashkb.perception.io import atomic_write_text
    from dashkb.perception.maps import save_map_yaml
    from dashkb.perception.occupancy import occupancy_map_from_log_odds

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    grid = occupancy_map_from_log_odds(result.grid, name=stem)
    yaml_path = save_map_yaml(grid, out / f"{stem}.yaml")
    png = out / f"{stem}.png"
    draw_slam_map(result, png)
    lines = ["timestamp,x,y,theta"]
    for t, (x, y, th) in zip(result.timestamps.tolist(), result.poses.tolist()):
        lines.append(f"{t!r},{x:.6f},{y:.6f},{th:.6f}")
    csv = atomic_write_text(out / "trajectory.csv", "\n".join(lines) + "\n")
    return {"yaml": yaml_path, "pgm": yaml_path.with_suffix(".pgm"), "png": png, "csv": csv}
