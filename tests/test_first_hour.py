"""A new user's first hour: what the command line says before it plans, and what it refuses.

Each of these ran wrong once on a fresh clone: an optional module missing (exit 2, one short line,
before planning), an output path that cannot be written (named as given, before planning),
``--rate`` without ``--trajectory``, ``apf3d figure`` on a 3-D arm, the silent first compile.
The exit codes and the stderr line are those of a real ``python`` process.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from apf3d import cli
from apf3d.exceptions import InvalidParameter

ROOT = Path(__file__).resolve().parent.parent
TABLE = str(ROOT / "scenes" / "panda_table.toml")
FIG6 = str(ROOT / "scenes" / "paper_fig6.toml")


def run_python(code: str, cwd: Path, env: dict[str, str] | None = None
               ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=cwd, text=True,
                          capture_output=True, timeout=300, env={**os.environ, **(env or {})})


def run_without(module: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    """``apf3d ARGS`` in a new process in which ``import MODULE`` fails (as if not installed)."""
    return run_python(f"""
        import sys
        from importlib.abc import MetaPathFinder

        class Hide(MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == {module!r} or name.startswith({module!r} + "."):
                    raise ModuleNotFoundError(f"No module named {{name!r}}")
                return None

        sys.meta_path.insert(0, Hide())
        for name in [m for m in sys.modules if m == {module!r} or m.startswith({module!r} + ".")]:
            del sys.modules[name]
        from apf3d.cli import main
        raise SystemExit(main({args!r}))
        """, cwd)


def assert_one_line(proc: subprocess.CompletedProcess[str], pattern: str) -> None:
    """Exit 2, one ``apf3d: error:`` line matching ``pattern``, nothing planned (no stdout)."""
    assert proc.returncode == 2, proc
    assert proc.stdout == "", proc  # said before planning: no "scene: ... status: ..." lines
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("apf3d: error: "), proc.stderr
    assert re.search(pattern, lines[0]), (pattern, lines[0])


# ------------------------------------------------------------------- optional dependencies
@pytest.mark.parametrize(("module", "args", "line"), [
    ("toppra", ["plan", TABLE, "--trajectory", "T.json"],
     r"--trajectory needs toppra, which is not installed: pip install 'apf3d\[trajectory\]'$"),
    ("matplotlib", ["plan", TABLE, "--plot", "P.png"],
     r"--plot needs matplotlib, which is not installed: pip install 'apf3d\[plot\]'$"),
    ("matplotlib", ["figure", FIG6, "--out", "F.png"],
     r"apf3d figure needs matplotlib, .*'apf3d\[plot\]'$"),
    ("ompl", ["bench", "missing.json", "--planner", "apf,hybrid,rrtconnect"],
     r"--planner hybrid needs ompl, which is not installed: pip install 'apf3d\[ompl\]'$"),
    ("yaml", ["import-mbm", "missing_dir", "out"],
     r"apf3d import-mbm needs pyyaml, which is not installed: pip install 'apf3d\[mbm\]'$"),
], ids=["trajectory-toppra", "plot-matplotlib", "figure-matplotlib", "hybrid-ompl", "mbm-yaml"])
def test_a_missing_extra_is_one_short_line_before_planning(tmp_path: Path, module: str,
                                                           args: list[str], line: str) -> None:
    proc = run_without(module, args, tmp_path)
    assert_one_line(proc, line)
    assert len(proc.stderr) < 100, proc.stderr  # short: once, not the five times it once was
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_the_extras_are_not_needed_without_their_options(tmp_path: Path) -> None:
    proc = run_without("toppra", ["plan", TABLE, "--out", "R.json"], tmp_path)
    assert proc.returncode == 0 and proc.stderr == "", proc
    assert (tmp_path / "R.json").is_file()


def test_the_readme_says_which_extra_each_option_needs() -> None:
    text = (ROOT / "README.md").read_text()
    for option, extra in [("--trajectory", "trajectory"), ("--plot", "plot"),
                          ("apf3d figure", "plot"), ("--planner hybrid", "ompl"),
                          ("import-mbm", "mbm")]:
        assert re.search(rf"{re.escape(option)}[^\n]*apf3d\[{extra}\]", text), option


# ------------------------------------------------------------------------- output paths
@pytest.mark.parametrize("args", [
    ["plan", TABLE, "--out", "/proc/apf3d_r.json"],
    ["plan", TABLE, "--html", "/proc/apf3d_r.html"],
    ["plan", TABLE, "--plot", "/proc/apf3d_r.png"],
    ["plan", TABLE, "--trajectory", "/proc/apf3d_t.json"],
    ["show", TABLE, "--html", "/proc/apf3d_s.html"],
    ["bench", "missing.json", "--out", "/proc/apf3d_b.json"],
], ids=["out", "html", "plot", "trajectory", "show", "bench"])
def test_an_unwritable_output_is_named_before_planning(tmp_path: Path, args: list[str]) -> None:
    proc = run_python(f"from apf3d.cli import main; raise SystemExit(main({args!r}))", tmp_path)
    given = args[-1]
    assert_one_line(proc, rf"^apf3d: error: cannot write {re.escape(given)}: cannot create a "
                          r"file in folder /proc: ")
    assert ".tmp" not in proc.stderr


def test_output_paths_checked_up_front(tmp_path: Path) -> None:
    """Folders, missing folders and files in /proc are refused; /dev/null and new or existing
    files in a writable folder are accepted, and the check leaves no file behind."""
    (tmp_path / "old.json").write_text("{}")
    for ok in ["/dev/null", str(tmp_path / "new.json"), str(tmp_path / "old.json")]:
        cli._check_writable(ok)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.json"]
    for bad, reason in [(str(tmp_path), "it is a folder"),
                        (str(tmp_path / "no" / "x.json"), "folder .* does not exist"),
                        ("/proc/x.json", "cannot create a file in folder /proc")]:
        with pytest.raises(InvalidParameter, match=reason):
            cli._check_writable(bad)


# ------------------------------------------------------------------------ refused options
def test_rate_without_trajectory_is_an_error(tmp_path: Path) -> None:
    args = ["plan", TABLE, "--rate", "50"]
    proc = run_python(f"from apf3d.cli import main; raise SystemExit(main({args!r}))", tmp_path)
    assert_one_line(proc, r"--rate needs --trajectory")


def test_figure_refuses_a_3d_arm(tmp_path: Path) -> None:
    args = ["figure", TABLE, "--out", "F.png"]
    proc = run_python(f"from apf3d.cli import main; raise SystemExit(main({args!r}))", tmp_path)
    assert_one_line(proc, r"--kind run draws the planar arm's plane \(planar3 only\); this "
                          r"scene's robot is panda \(3-D\): use --kind cspace or result$")
    assert not (tmp_path / "F.png").exists()


def test_show_says_it_needs_html(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    assert re.search(r"show\s+render a scene .*\(--html OUT\.html, required\)",
                     " ".join(capsys.readouterr().out.split()))
    with pytest.raises(SystemExit) as info:
        cli.main(["show", TABLE])
    assert info.value.code == 2
    assert "the following arguments are required: --html" in capsys.readouterr().err
    readme = (ROOT / "README.md").read_text()
    assert re.search(r"^apf3d show SCENE\.toml --html OUT\.html", readme, re.M)


# ------------------------------------------------------------------------- first compile
def test_a_cold_kernel_cache_is_detected(tmp_path: Path) -> None:
    """An empty numba cache folder is cold; the package's own cache is warm once planned."""
    code = "from apf3d.cli import _kernels_cached; print(_kernels_cached())"
    cold = run_python(code, tmp_path, env={"NUMBA_CACHE_DIR": str(tmp_path / "cache")})
    assert cold.stdout == "False\n", cold
    from apf3d.planning.potential import warm_up

    warm_up()
    assert cli._kernels_cached()


def test_a_cold_cache_is_announced_once_on_stderr(monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(cli, "_kernels_cached", lambda: False)
    assert cli.main(["plan", FIG6]) == 0
    captured = capsys.readouterr()
    assert captured.err == "compiling apf3d kernels, first run only (~40 s)...\n"
    assert captured.out.startswith("scene: paper_fig6")
    assert cli.main(["show", FIG6, "--html", "/dev/null"]) == 0  # show plans nothing: no word
    assert capsys.readouterr().err == ""
    readme = (ROOT / "README.md").read_text()
    assert "compiling apf3d kernels, first run only" in readme


# ------------------------------------------------------------------------- tables
def _right_edges_line_up(text: str, right: list[str], left: list[str]) -> None:
    """Every value of the table ends where its (right-aligned) header ends, and starts where its
    (left-aligned) header starts."""
    head, rule, *rows = text.splitlines()
    assert set(rule) == {"-"} and len(rule) == len(head)
    for name in right:
        end = head.index(name) + len(name)
        for row in rows:
            assert row[end - 1] != " " and (end == len(row) or row[end] == " "), (name, row)
    for name in left:
        start = head.index(name)
        for row in rows:
            assert row[start] != " " and (start == 0 or row[start - 1] == " "), (name, row)


def test_bench_table_columns_line_up() -> None:
    from apf3d.tools import bench

    def row(set_name: str, status: str, success: bool, t: float | None) -> dict:
        return {"set": set_name, "name": "x", "status": status, "success": success,
                "planning_time_s": t, "iterations": 3, "path_length_rad": 1.25,
                "min_clearance_m": 0.0123, "path": []}

    problems = [row("shelf", "REACHED", True, 0.0123), row("shelf", "STUCK", False, 1.5),
                row("shelf", "INVALID", False, None), row("bin", "REACHED", True, 0.2)]
    text = bench.format_table(bench.summarize(problems), "apf")
    _right_edges_line_up(text, ["invalid", "median ms", "p95 ms", "path rad", "min clear mm",
                                "escapes", "false succ"], ["planner", "set"])
    head, _, *rows = text.splitlines()
    solved_end = head.index("solved") + len("solved")
    assert all(r[:solved_end].endswith("%") for r in rows), rows  # "1/2    50%" under "solved"


def test_profile_parts_add_up_and_say_what_they_are() -> None:
    from apf3d.tools.step_profile import format_profile, profile_step

    row = profile_step("planar3", 2, samples=4, repeats=1)
    means = row["breakdown_mean"]
    assert set(means) == set(row["breakdown"]) and all(v > 0 for v in means.values())
    text = format_profile([row])
    head, _, line, note = text.splitlines()
    assert "= sum" in head and "add up to '= sum'" in note and "mean" in note
    cells = [float(x) for x in line.split("|")[1].split()]
    assert abs(sum(cells[:-1]) - cells[-1]) <= 0.05 * len(cells)  # rounding of the cells
    _right_edges_line_up("\n".join([head, "-" * len(head), line]),
                         ["obstacles", "median us", "p95 us", "C++ floor us", "ratio",
                          "kinematics", "= sum"], ["robot"])


# ------------------------------------------------------------------------- install size
def test_core_dependencies_are_only_what_the_core_imports() -> None:
    """The default install is lean: no package that only an extra needs, and the README says
    what takes the space."""
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = {re.split(r"[<>=!~ \[]", d, maxsplit=1)[0] for d in project["dependencies"]}
    # tqdm: the progress bar of the core commands bench, sweep and stress (0.6 MB, no deps)
    assert core == {"pin", "coal", "example-robot-data", "numpy", "numba", "meshcat", "tqdm"}
    extras = project["optional-dependencies"]
    for extra, dist in [("plot", "matplotlib"), ("ompl", "ompl"), ("trajectory", "toppra"),
                        ("mbm", "pyyaml"), ("dask", "dask[distributed]"), ("ray", "ray")]:
        assert any(d.startswith(dist) for d in extras[extra]) and dist not in core
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Install size", 1)[1].split("\n## ", 1)[0]
    for what in ("example-robot-data", "llvmlite", "cmeel-boost", "meshcat", "scipy", "tqdm"):
        assert what in section, what
