"""The ``apf3d`` command line.

Exit codes: 0 success, 1 valid input but not solved, 2 invalid input (one line on stderr, never a
traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import stat
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from apf3d.exceptions import Apf3dError

EXIT_OK, EXIT_UNSOLVED, EXIT_INVALID = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse that exits 2 with one line on stderr."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"apf3d: error: {message}\n")
        raise SystemExit(EXIT_INVALID)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = _Parser(prog="apf3d", description="Artificial potential field planning for arms.")
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)

    p = sub.add_parser("plan", help="plan one TOML scene")
    p.add_argument("scene", help="scene file (.toml)")
    p.add_argument("--out", help="write the result as JSON")
    p.add_argument("--html", help="write a self-contained HTML replay")
    p.add_argument("--plot", help="write a PNG figure of the run (needs matplotlib: "
                                   "apf3d[plot])")
    p.add_argument("--visual", action="store_true", help="replay with the visual meshes")
    p.add_argument("--control-points", action="store_true",
                   help="draw the nearest-point segments in the replay")
    p.add_argument("--set", action="append", default=[], metavar="OPTION=VALUE",
                   help="override a planner option (repeatable), e.g. --set max_iterations=500")
    p.add_argument("--trajectory", metavar="OUT.json",
                   help="write the executable trajectory (simplified, smoothed, time-optimal "
                        "within the joint limits, re-validated) sampled at --rate; with --html "
                        "the replay plays it in real time (needs toppra: apf3d[trajectory])")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="sampling rate of --trajectory (default 100 Hz; only with --trajectory)")

    b = sub.add_parser("bench", help="run problem-set/1 files and TOML scenes")
    b.add_argument("files", nargs="+")
    b.add_argument("--planner", default="apf",
                   help="planner(s), comma-separated: apf, hybrid, rrtconnect, vamp, vamp-exact "
                        "(hybrid, rrtconnect and vamp-exact need OMPL: apf3d[ompl]; vamp and "
                        "vamp-exact need vamp-planner, see docs/benchmarks.md); with several, "
                        "a comparison table follows")
    b.add_argument("--workers", type=int, default=1)
    b.add_argument("--out", help="write BENCH.json")
    b.add_argument("--limit", type=int, default=0, help="run only the first N problems per file")
    b.add_argument("--every", type=int, default=1, help="run every k-th problem")
    b.add_argument("--split", type=int, default=0,
                   help="also summarise problems with index < SPLIT (tuning) and >= SPLIT apart")
    b.add_argument("--set", action="append", default=[], metavar="OPTION=VALUE")
    b.add_argument("--verify-against", nargs="+", default=None, metavar="ORIGINAL",
                   help="re-check every success against the original (primitive) obstacles of "
                        "the same-named problem: one problem-set file per benched file, in the "
                        "same order, or one directory holding files of the same names; a path "
                        "that touches them is a false success")
    _add_run_options(b, "BENCH")

    sw = sub.add_parser("sweep", help="run the cross product of planner option values on the "
                                      "same problems: one comparison table and a plot")
    sw.add_argument("files", nargs="+", help="problem-set/1 JSON files or TOML scenes")
    sw.add_argument("--planner", default="apf", choices=["apf", "hybrid", "rrtconnect"])
    sw.add_argument("--grid", action="append", default=[], metavar="OPTION=V1,V2,...",
                    help="values of one planner option (repeatable; the cross product runs)")
    sw.add_argument("--set", action="append", default=[], metavar="OPTION=VALUE",
                    help="an option held fixed in every setting")
    sw.add_argument("--workers", type=int, default=1)
    sw.add_argument("--limit", type=int, default=0, help="run only the first N problems per file")
    sw.add_argument("--every", type=int, default=1, help="run every k-th problem")
    sw.add_argument("--out", default="SWEEP.json",
                    help="write SWEEP.json, the table (SWEEP.txt) and the journal (SWEEP.jsonl)")
    sw.add_argument("--plot", help="PNG of the comparison (default: beside --out; needs "
                                   "matplotlib: apf3d[plot])")
    _add_run_options(sw, "SWEEP")

    c = sub.add_parser("cloudify", help="turn a problem set's obstacles into point clouds "
                                        "sampled on their surfaces")
    c.add_argument("problems", help="problem-set/1 JSON file")
    c.add_argument("out_dir", help="folder of the new set (same file name) and its clouds/")
    c.add_argument("--spacing", type=float, required=True, help="sample spacing (m)")
    c.add_argument("--noise", type=float, default=0.0, help="Gaussian noise sigma (m)")
    c.add_argument("--seed", type=int, default=0, help="noise seed")
    c.add_argument("--keep", nargs="+", default=[], metavar="NAME_PREFIX",
                   help="obstacles whose names start with a prefix stay primitives")

    bt = sub.add_parser("bench-trajectory",
                        help="APF + simplify + smooth against RRTConnect + shortcut: path "
                             "lengths and trajectory durations on problem-set/1 files")
    bt.add_argument("files", nargs="+", help="problem-set/1 JSON files or TOML scenes")
    bt.add_argument("--every", type=int, default=10, help="every k-th problem per file")
    bt.add_argument("--limit", type=int, default=0, help="at most N problems per file")
    bt.add_argument("--time-limit", type=float, default=5.0, help="RRTConnect limit (s)")
    bt.add_argument("--seed", type=int, default=0)
    bt.add_argument("--out", help="also write the per-problem rows as JSON")

    f = sub.add_parser("profile", help="time one full APF step")
    f.add_argument("--robot", default="panda")
    f.add_argument("--obstacles", type=int, nargs="+", default=[10])
    f.add_argument("--samples", type=int, default=300)
    f.add_argument("--control-points", default="nearest", choices=["nearest", "paper"])
    f.add_argument("--points", type=int, nargs="+", default=None, metavar="N",
                   help="instead: ingest ms and the APF step among N cloud points on 10 random "
                        "boxes, next to the step among 10 primitives")
    f.add_argument("--validation", nargs="+", default=None, metavar="PROBLEMS",
                   help="instead: validate_path's cost with and without the certification "
                        "between samples, on the APF paths of these problem-set/1 files")
    f.add_argument("--every", type=int, default=5, help="with --validation: every k-th problem")
    f.add_argument("--out", help="write PROFILE.json")

    ep = sub.add_parser("edge-profile",
                        help="time exact edge checks near obstacles: sampling against the "
                             "compiled conservative advancement")
    ep.add_argument("files", nargs="+", help="problem-set/1 JSON files or TOML scenes")
    ep.add_argument("--edges", type=int, default=200, help="edges per file")
    ep.add_argument("--resolution", type=float, default=0.005, help="rad between checks")
    ep.add_argument("--seed", type=int, default=0)
    ep.add_argument("--out", help="write the rows as JSON")

    m = sub.add_parser("import-mbm",
                       help="convert MotionBenchMaker YAML problems (needs pyyaml: apf3d[mbm])")
    m.add_argument("source", help="archive (.tar.bz2/.tar.gz/.tar) or directory")
    m.add_argument("out_dir")

    sh = sub.add_parser("show", help="render a scene (start and goal poses) without planning "
                                     "into an HTML file (--html OUT.html, required)")
    sh.add_argument("scene")
    sh.add_argument("--html", required=True, help="HTML file to write (required)")
    sh.add_argument("--visual", action="store_true", help="visual meshes instead of collision")

    fg = sub.add_parser("figure", help="the paper's figures for a scene (Fig. 1/5, 3/4, 6-8; "
                                       "needs matplotlib: apf3d[plot])")
    fg.add_argument("scene")
    fg.add_argument("--out", required=True, help="PNG file")
    fg.add_argument("--kind", default="run", choices=["run", "cspace", "potentials", "result"],
                    help="run: end-effector trajectory and arm sweep (Fig. 6-8, planar3 only); "
                         "cspace: C-space obstacle map of joints 1-2 with the path (Fig. 1, 5); "
                         "potentials: the potential surfaces in the arm's plane (Fig. 3, 4, "
                         "planar3 only); result: clearance/potential/joints")
    fg.add_argument("--resolution", type=int, default=120, help="grid cells per axis")

    st = sub.add_parser("stress", help="plan random scenes and re-check every success")
    st.add_argument("--robot", default="planar3",
                    help="a Robot.from_example name: panda, ur5, xarm7, ... (default planar3)")
    st.add_argument("--scenes", type=int, default=100, help="number of random scenes")
    st.add_argument("--seed", type=int, default=0, help="generator seed (>= 0)")
    st.add_argument("--workers", type=int, default=1, help="processes")
    st.add_argument("--out", help="write STRESS.json")
    st.add_argument("--progress", action="store_true",
                    help="show the progress bar even when stderr is not a terminal")
    st.add_argument("--set", action="append", default=[], metavar="OPTION=VALUE",
                    help="override a planner option (repeatable), e.g. --set max_iterations=300")
    st.add_argument("--kind", default="random", choices=["random", "clutter"],
                    help="random: obstacles anywhere around the arm; clutter: a tabletop, 3-8 "
                         "objects between the start and the goal, the straight segment blocked")
    st.add_argument("--reference", type=float, default=0.0, metavar="SECONDS",
                    help="also plan every problem with OMPL RRTConnect within SECONDS (the "
                         "reachable reference; apf3d[ompl])")

    ar = sub.add_parser("arms", help="the example arms: DoF, frames, geometry, load times")
    ar.add_argument("names", nargs="*", help="arms (default: every example robot)")
    ar.add_argument("--no-timing", action="store_true", help="skip the load-time columns")
    return parser


def _add_run_options(p: argparse.ArgumentParser, name: str) -> None:
    """Where the problems run, the journal and the progress bar (bench and sweep)."""
    p.add_argument("--executor", default="process", choices=["process", "dask", "ray"],
                   help="process: a local process pool of --workers (1: this process); dask "
                        "or ray: a cluster (apf3d[dask], apf3d[ray])")
    p.add_argument("--address", default=None,
                   help="the dask scheduler (tcp://HOST:8786) or ray head (HOST:PORT); 'local' "
                        "(the default) starts a local cluster of --workers on loopback")
    p.add_argument("--resume", action="store_true",
                   help=f"skip the problems already in {name}.jsonl (beside --out)")
    p.add_argument("--progress", action="store_true",
                   help="show the progress bar even when stderr is not a terminal")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``apf3d`` console script."""
    args = build_parser().parse_args(argv)
    if args.version:
        from apf3d import __version__

        print(__version__)
        return EXIT_OK
    if not args.command:
        build_parser().print_help()
        sys.stderr.write("apf3d: error: a command is required (plan, bench, profile, ...)\n")
        return EXIT_INVALID
    handlers = {"plan": _plan, "bench": _bench, "sweep": _sweep,
                "bench-trajectory": _bench_trajectory,
                "profile": _profile, "edge-profile": _edge_profile,
                "import-mbm": _import_mbm, "figure": _figure, "show": _show,
                "stress": _stress, "cloudify": _cloudify, "arms": _arms}
    try:
        _check_arguments(args)
        _say_if_compiling(args)
        return int(handlers[args.command](args))
    except Apf3dError as exc:
        sys.stderr.write(f"apf3d: error: {_one_line(exc)}\n")
        return EXIT_INVALID
    except BrokenPipeError:
        # the reader of our output went away (`apf3d plan ... | head`): not an input error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as exc:
        sys.stderr.write(f"apf3d: error: {exc.filename or ''}: {exc.strerror or exc}\n")
        return EXIT_INVALID
    except KeyboardInterrupt:
        sys.stderr.write("apf3d: interrupted\n")
        return 130


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _parse_sets(items: Sequence[str]) -> dict[str, Any]:
    from apf3d.exceptions import InvalidParameter

    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise InvalidParameter(f"--set expects OPTION=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            out[key.strip()] = raw
    return out


#: The optional modules: import name -> (distribution, the apf3d extra that installs it).
_OPTIONAL = {"toppra": ("toppra", "trajectory"), "matplotlib": ("matplotlib", "plot"),
             "ompl.geometric": ("ompl", "ompl"), "yaml": ("pyyaml", "mbm"),
             "distributed": ("dask[distributed]", "dask"), "ray": ("ray", "ray")}
#: The modules holding the planner's numba kernels (compiled on first use, cached on disk).
_KERNEL_MODULES = ("apf3d.geometry.kinematics", "apf3d.geometry.gjk", "apf3d.collision.distance",
                   "apf3d.planning.fields", "apf3d.planning.potential", "apf3d.planning.route")
_PLANNING_COMMANDS = {"plan", "bench", "sweep", "profile", "edge-profile", "figure", "stress"}
#: The figure kinds that draw the z = 0 plane of the planar arm (the others work for any arm).
_PLANAR_KINDS = ("run", "potentials")


def _check_arguments(args: argparse.Namespace) -> None:
    """Everything that can be checked before planning: option combinations, the optional
    modules the options need, and that every output path can be written.

    Raises:
        InvalidParameter: the first problem found, naming the option or the path as given.
    """
    from apf3d.exceptions import InvalidParameter

    if args.command == "plan" and args.rate is not None:
        if not args.trajectory:
            raise InvalidParameter("--rate needs --trajectory (it is the trajectory's sampling "
                                   "rate)")
        if not (args.rate > 0 and args.rate < float("inf")):
            raise InvalidParameter(f"--rate must be a positive number of Hz, got {args.rate}")
    for module, option in _needed_modules(args):
        _require(module, option)
    for path in _output_paths(args):
        _check_writable(path)


def _needed_modules(args: argparse.Namespace) -> list[tuple[str, str]]:
    """(module, the option that needs it) for the optional modules this command will import."""
    needs: list[tuple[str, str]] = []
    if args.command == "plan":
        needs += [("toppra", "--trajectory")] if args.trajectory else []
        needs += [("matplotlib", "--plot")] if args.plot else []
    elif args.command == "figure":
        needs.append(("matplotlib", "apf3d figure"))
    elif args.command == "import-mbm":
        needs.append(("yaml", "apf3d import-mbm"))
    elif args.command == "bench":
        planners = {p.strip() for p in args.planner.split(",")}
        needs += [("ompl.geometric", f"--planner {p}") for p in ("hybrid", "rrtconnect",
                                                                 "vamp-exact")
                  if p in planners][:1]
        needs += [("vamp", f"--planner {p}") for p in ("vamp", "vamp-exact")
                  if p in planners][:1]
    elif args.command == "stress" and args.reference > 0:
        needs.append(("ompl.geometric", "apf3d stress --reference"))
    if args.command in ("bench", "sweep") and args.executor != "process":
        needs.append(("distributed" if args.executor == "dask" else "ray",
                      f"--executor {args.executor}"))
    return needs


def _require(module: str, option: str) -> None:
    """Import ``module`` or raise one short line saying which extra installs it."""
    from apf3d.exceptions import InvalidParameter

    try:
        importlib.import_module(module)
    except ImportError:
        if module == "vamp":
            from apf3d.planning.vamp import MISSING_VAMP

            raise InvalidParameter(f"{option} needs {MISSING_VAMP}") from None
        dist, extra = _OPTIONAL[module]
        raise InvalidParameter(f"{option} needs {dist}, which is not installed: "
                               f"pip install 'apf3d[{extra}]'") from None


def _output_paths(args: argparse.Namespace) -> list[str]:
    """The files this command will write, as the user gave them."""
    names = {"plan": ("out", "html", "plot", "trajectory"), "show": ("html",),
             "sweep": ("out", "plot")}
    paths = [getattr(args, name, None) for name in names.get(args.command, ("out",))]
    return [p for p in paths if p is not None]


def _check_writable(path: str) -> None:
    """Raise unless ``path`` can be written the way apf3d writes files (a new file next to it,
    then renamed over it; devices and FIFOs directly)."""
    from apf3d.exceptions import InvalidParameter

    given = Path(path)
    if given.is_dir():
        raise InvalidParameter(f"cannot write {path}: it is a folder")
    try:
        mode: int | None = os.stat(given).st_mode
    except OSError:
        mode = None
    if mode is not None and (stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)):
        if not os.access(given, os.W_OK):
            raise InvalidParameter(f"cannot write {path}: permission denied")
        return
    parent = given.resolve().parent
    if not parent.is_dir():
        raise InvalidParameter(f"cannot write {path}: folder {parent} does not exist")
    try:  # a real file in that folder: access() says yes to root even in /proc
        with tempfile.NamedTemporaryFile(dir=parent, prefix=".apf3d-probe."):
            pass
    except OSError as exc:
        raise InvalidParameter(f"cannot write {path}: cannot create a file in folder {parent}: "
                               f"{exc.strerror or exc}") from None


def _say_if_compiling(args: argparse.Namespace) -> None:
    """One line on stderr before a planning command compiles the kernels (a cold cache)."""
    if args.command in _PLANNING_COMMANDS and not _kernels_cached():
        sys.stderr.write("compiling apf3d kernels, first run only (~40 s)...\n")
        sys.stderr.flush()


def _kernels_cached() -> bool:
    """Whether numba's cache holds compiled kernels of every kernel module (their index files,
    ``<module>.<function>-<line>.pyXY.nbi``, in the folder numba caches that module in)."""
    from numba.core.caching import FunctionCache
    from numba.core.registry import CPUDispatcher

    for name in _KERNEL_MODULES:
        module = importlib.import_module(name)
        kernels = [k for k in vars(module).values()
                   if isinstance(k, CPUDispatcher) and k.__module__ == name]
        if not kernels:
            continue
        folder = Path(FunctionCache(kernels[0].py_func).cache_path)
        stem = Path(module.__file__ or "").stem
        if not any(folder.glob(f"{stem}.*.nbi")):
            return False
    return True


def _plan(args: argparse.Namespace) -> int:
    from apf3d.planning.apf import plan
    from apf3d.problems.loading import load_scene

    rate = 100.0 if args.rate is None else args.rate
    scene = load_scene(args.scene)
    result = plan(scene, _parse_sets(args.set) or None)
    print(f"scene: {scene.name}  robot: {scene.robot.name}")
    print(f"status: {result.status.value}  success: {result.success}")
    print(f"iterations: {result.iterations}  planning time: {result.planning_time_s * 1e3:.1f} ms")
    print(f"minimum clearance: {result.min_clearance * 1e3:.1f} mm  "
          f"path length: {result.path_length:.3f} rad")
    if result.validation.collision is not None:
        print(f"validation: {result.validation.collision}")
    if args.out:
        result.save(args.out)
    trajectory = None
    if args.trajectory and not result.success:
        sys.stderr.write(f"apf3d: no trajectory written to {args.trajectory}: "
                         "the plan did not succeed\n")
    elif args.trajectory:
        from apf3d.trajectory.smoothing import TrajectoryError, make_trajectory

        try:
            trajectory = make_trajectory(scene.robot, scene, result, rate_hz=rate)
        except TrajectoryError as exc:
            sys.stderr.write(f"apf3d: error: no trajectory: {_one_line(exc)}\n")
        else:
            trajectory.to_json(args.trajectory, rate)
            print(f"trajectory: {trajectory.duration:.3f} s at {rate:g} Hz "
                  f"-> {args.trajectory}")
    if args.html:
        from apf3d.viz.replay import record_html

        replay, times = result, None
        if trajectory is not None:  # replay the executable motion in real time
            import dataclasses

            times, q, _, _ = trajectory.sample(rate)
            replay = dataclasses.replace(result, path=q, t=times)
        record_html(replay, scene, args.html, visual=args.visual,
                    control_points=args.control_points, t=times)
    if args.plot:
        from apf3d.viz.plots import plot_result

        plot_result(result, scene, args.plot)
    if args.trajectory and trajectory is None:
        return EXIT_UNSOLVED
    return EXIT_OK if result.success else EXIT_UNSOLVED


def _bench(args: argparse.Namespace) -> int:
    import time

    from apf3d.result import write_json_atomic
    from apf3d.tools import bench, executors

    planners = [p.strip() for p in args.planner.split(",") if p.strip()]
    for p in planners:
        if p not in bench.PLANNERS:
            from apf3d.exceptions import InvalidParameter

            raise InvalidParameter(f"unknown planner {p!r}; valid: {', '.join(bench.PLANNERS)}")
    options = _parse_sets(args.set)
    out: dict[str, Any] = {"planners": planners, "runs": {}}
    verify = bench.pair_originals(args.files, args.verify_against)
    workers: dict[int, int] = {}
    t0 = time.perf_counter()
    with _journal(args) as journal, executors.open_pool(_pool_spec(args)) as pool:
        for planner in planners:
            tasks = _select(bench.list_tasks(args.files, planner, options, verify), args.limit,
                            args.every)
            problems = bench.run_benchmark(tasks, pool, bench.progress_bar(force=args.progress),
                                           journal, workers)
            summary = bench.summarize(problems, args.split)
            print(bench.format_table(summary, planner))
            if planner == "apf":
                print(bench.format_strategies(problems))
            out["runs"][planner] = {"problems": problems, "summary": summary}
    _say_run(args, time.perf_counter() - t0, workers)
    if len(planners) > 1:
        print(bench.format_comparison(out["runs"]))
    if args.out:
        first = out["runs"][planners[0]]
        write_json_atomic(args.out, {"planner": planners[0], "problems": first["problems"],
                                     "summary": first["summary"], "runs": out["runs"]})
    crashes = sum(r["summary"]["all"]["crashes"] for r in out["runs"].values())
    return EXIT_UNSOLVED if crashes else EXIT_OK


def _pool_spec(args: argparse.Namespace) -> Any:
    from apf3d.tools.executors import PoolSpec

    return PoolSpec(args.executor, args.workers, args.address)


def _journal(args: argparse.Namespace) -> Any:
    """The journal beside --out (none without --out, or for a device such as /dev/null)."""
    from apf3d.exceptions import InvalidParameter
    from apf3d.tools.journal import Journal, journal_path

    if not args.out or (os.path.exists(args.out) and not os.path.isfile(args.out)):
        if args.resume:
            raise InvalidParameter("--resume needs --out (the journal is kept beside it)")
        return contextlib.nullcontext(None)
    path = journal_path(args.out)
    journal = Journal(path, resume=args.resume)
    if journal.earlier:
        sys.stderr.write(f"apf3d: {path} held {journal.earlier} results of an earlier run: "
                         "starting over (--resume continues a run)\n")
    elif args.resume:
        sys.stderr.write(f"apf3d: resuming: {len(journal.done)} results in {path}\n")
    return journal


def _say_run(args: argparse.Namespace, wall_s: float, workers: dict[int, int]) -> None:
    """Wall time, and how many robot models each worker process loaded, on stderr."""
    where = ("this process" if args.executor == "process" and args.workers == 1 else
             f"{args.executor} ({args.workers} workers)")
    loads = sorted(workers.values())
    sys.stderr.write(f"wall time: {wall_s:.1f} s on {where}; robot models loaded per worker "
                     f"process: {loads} ({len(loads)} processes)\n")


def _sweep(args: argparse.Namespace) -> int:
    from apf3d.result import write_json_atomic, write_text_atomic
    from apf3d.tools import bench, executors, sweep

    grid = sweep.parse_grid(args.grid)
    with _journal(args) as journal, executors.open_pool(_pool_spec(args)) as pool:
        report = sweep.run_sweep(args.files, args.planner, grid, _parse_sets(args.set),
                                 lambda t: _select(t, args.limit, args.every), pool,
                                 bench.progress_bar(force=args.progress), journal)
    table = sweep.format_sweep(report)
    print(table)
    write_json_atomic(args.out, report)
    write_text_atomic(Path(args.out).with_suffix(".txt"), table + "\n")
    plot = args.plot or str(Path(args.out).with_suffix(".png"))
    try:
        importlib.import_module("matplotlib")
    except ImportError:
        print("no plot: matplotlib is not installed (pip install 'apf3d[plot]')")
    else:
        from apf3d.viz.plots import plot_sweep

        plot_sweep(report, plot)
        print(f"plot: {plot}")
    return EXIT_OK


def _select(tasks: list, limit: int, every: int) -> list:
    by_file: dict[str, list] = {}
    for t in tasks:
        by_file.setdefault(t.file, []).append(t)
    chosen = []
    for items in by_file.values():
        items = items[:: max(1, every)]
        chosen += items[:limit] if limit > 0 else items
    return chosen


def _bench_trajectory(args: argparse.Namespace) -> int:
    """The trajectory benchmark (:mod:`apf3d.tools.trajectory_bench`): the table on stdout,
    one progress line per problem on stderr."""
    import time

    from apf3d.result import write_json_atomic
    from apf3d.tools.trajectory_bench import compare_on_problems, format_trajectory_comparison

    _check_writable(args.out)
    t0 = time.perf_counter()
    rows = compare_on_problems(args.files, every=args.every, limit=args.limit,
                               time_limit=args.time_limit, seed=args.seed,
                               progress=lambda s: print(s, file=sys.stderr, flush=True))
    print(format_trajectory_comparison(rows))
    print(f"wall time: {time.perf_counter() - t0:.0f} s")
    if args.out:
        write_json_atomic(args.out, rows)
    return EXIT_OK


def _edge_profile(args: argparse.Namespace) -> int:
    from apf3d.result import write_json_atomic
    from apf3d.tools.edge_profile import format_edges, profile_edges

    rows = profile_edges(args.files, edges=args.edges, resolution=args.resolution,
                         seed=args.seed)
    print(format_edges(rows))
    if args.out:
        write_json_atomic(args.out, {"runs": rows})
    return EXIT_OK


def _profile(args: argparse.Namespace) -> int:
    from apf3d.result import write_json_atomic

    if args.validation is not None:
        from apf3d.tools.validation_profile import format_validation, profile_validation

        rows = profile_validation(args.validation, every=max(1, args.every))
        print(format_validation(rows))
        if args.out:
            write_json_atomic(args.out, {"paths": rows})
        return EXIT_OK
    if args.points is not None:
        from apf3d.exceptions import InvalidParameter
        from apf3d.tools.cloud_profile import format_cloud_steps, profile_cloud_steps

        if any(n < 1 for n in args.points):
            raise InvalidParameter(f"--points must be >= 1, got {args.points}")
        cloud_rows = profile_cloud_steps(args.robot, args.points, samples=args.samples)
        print(format_cloud_steps(cloud_rows))
        if args.out:
            write_json_atomic(args.out, {"runs": cloud_rows})
        return EXIT_OK
    from apf3d.tools.step_profile import format_profile, profile_step

    rows = [profile_step(args.robot, n, samples=args.samples, control_points=args.control_points)
            for n in args.obstacles]
    print(format_profile(rows))
    if args.out:
        write_json_atomic(args.out, rows[0] if len(rows) == 1 else {"runs": rows})
    return EXIT_OK


def _cloudify(args: argparse.Namespace) -> int:
    from apf3d.exceptions import InvalidParameter
    from apf3d.tools.cloudify import cloudify

    if not args.spacing > 0:
        raise InvalidParameter(f"--spacing must be > 0 (m), got {args.spacing}")
    path = cloudify(args.problems, args.out_dir, args.spacing, args.noise, args.keep, args.seed)
    print(path)
    return EXIT_OK


def _import_mbm(args: argparse.Namespace) -> int:
    from apf3d.problems.mbm_import import convert_mbm

    for path in convert_mbm(args.source, args.out_dir):
        print(path)
    return EXIT_OK


def _show(args: argparse.Namespace) -> int:
    from apf3d.problems.loading import load_scene
    from apf3d.viz.replay import show_scene

    scene = load_scene(args.scene)  # checks the start and goal collisions too
    show_scene(scene, args.html, visual=args.visual)
    print(args.html)
    return EXIT_OK


def _figure(args: argparse.Namespace) -> int:
    from apf3d.planning.apf import plan
    from apf3d.problems.loading import load_scene
    from apf3d.viz import plots
    from apf3d.viz.plots import plot_planar_run

    if args.resolution < 4:
        from apf3d.exceptions import InvalidParameter

        raise InvalidParameter(f"--resolution must be >= 4, got {args.resolution}")
    scene = load_scene(args.scene)
    if args.kind in _PLANAR_KINDS and scene.robot.name != "planar3":
        from apf3d.exceptions import InvalidParameter

        raise InvalidParameter(f"--kind {args.kind} draws the planar arm's plane (planar3 "
                               f"only); this scene's robot is {scene.robot.name} (3-D): use "
                               "--kind cspace or result")
    result = plan(scene)
    if args.kind == "run":
        plot_planar_run(result, scene, args.out)
    elif args.kind == "cspace":
        plots.plot_cspace_map(scene, resolution=args.resolution, out=args.out, result=result)
    elif args.kind == "potentials":
        plots.plot_potential_surfaces(scene, out=args.out, resolution=args.resolution)
    else:
        plots.plot_result(result, scene, args.out)
    print(f"{scene.name}: {result.status.value}, min clearance {result.min_clearance * 1e3:.1f} mm"
          f" -> {args.out}")
    return EXIT_OK if result.success else EXIT_UNSOLVED


def _stress(args: argparse.Namespace) -> int:
    """Random scenes, planned and re-checked; exit 1 on any false success or crash."""
    from apf3d.result import write_json_atomic
    from apf3d.tools import stress
    from apf3d.tools.bench import format_strategies, progress_bar

    report = stress.run_stress(args.robot, args.scenes, args.seed, workers=args.workers,
                               options=_parse_sets(args.set),
                               progress=progress_bar(force=args.progress, unit="scene"),
                               kind=args.kind, reference=args.reference)
    print(stress.format_table(report))
    print(format_strategies([{**c, "set": args.robot} for c in report["cases"]]))
    if args.out:
        write_json_atomic(args.out, report)
    summary = report["summary"]
    return EXIT_UNSOLVED if summary["false_successes"] or summary["crashes"] else EXIT_OK


def _arms(args: argparse.Namespace) -> int:
    """The table of example arms; load times from fresh processes (first, then cached)."""
    from apf3d.tools import arms

    print(arms.run(args.names or None, timed=not args.no_timing))
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
