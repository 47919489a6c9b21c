"""The documentation cannot rot: docs/api.md's Python blocks run as written, its list of public names is
``beaconloc.__all__``, docs/cli.md (with docs/simtwo.md) names every option of every command, and the
README's and docs' relative links point at files that exist.

Symbols
    blocks        the ```python fenced blocks of docs/api.md, executed in order in one namespace, in a
                  temporary working directory, with matplotlib's Agg backend
    fix           the one-scan example's result (``bl.Fix``) for the simulated pose ``true_pose``
    result        the recording example's ``bl.EvaluationResult`` (POSES.csv against TRUTH.csv)
    NEES          e^T C^-1 e for the pose error e = (dx, dy, dtheta) and covariance C; the truth lies
                  outside the 99.9 % ellipse when NEES > chi2_3(0.999) = 16.27
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

import beaconloc as bl

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
API_MD = DOCS / "api.md"
CHI2_3_999 = 16.266  # 99.9 % quantile of the chi-square distribution with 3 degrees of freedom


def python_blocks(text: str) -> list[str]:
    """The bodies of the ```python fenced blocks of a markdown text, in order."""
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_python_blocks_extracted_exactly():
    text = "intro\n```python\na = 1\n```\n```sh\nmake\n```\ntext\n```python\nb = a + 1\nprint(b)\n```\n"
    assert python_blocks(text) == ["a = 1\n", "b = a + 1\nprint(b)\n"]


@pytest.fixture(scope="module")
def api_run(tmp_path_factory):
    """Run every Python block of docs/api.md in a fresh temporary directory; return its namespace."""
    import matplotlib

    matplotlib.use("Agg")
    blocks = python_blocks(API_MD.read_text(encoding="utf-8"))
    assert len(blocks) >= 2, "docs/api.md: expected the one-scan and the recording examples"
    work = tmp_path_factory.mktemp("api_md")
    ns: dict = {"__name__": "__docs_api__"}
    mp = pytest.MonkeyPatch()
    mp.chdir(work)
    try:
        for k, code in enumerate(blocks):
            exec(compile(code, f"{API_MD}:block{k + 1}", "exec"), ns)
    finally:
        mp.undo()
    import matplotlib.pyplot as plt

    plt.close("all")
    ns["_work"] = work
    return ns


def test_top_level_example_is_the_documented_one():
    """The four lines of the top-level example (README, package docstring) appear as written."""
    text = API_MD.read_text(encoding="utf-8")
    for line in ('import beaconloc as bl', 'm = bl.load_map("robot-at-factory-lite-asym5")',
                 'lidar = bl.lidar_preset("simtwo")',
                 'fix = bl.Localizer(m, lidar).localize(bl.Scan.from_model(lidar, 0.0, ranges))'):
        assert line in python_blocks(text)[0], line


def test_one_scan_example_finds_the_pose_within_its_covariance(api_run):
    fix, truth = api_run["fix"], np.asarray(api_run["true_pose"], float)
    assert isinstance(fix, bl.Fix)
    assert fix.status == "ok" and fix.n_hypotheses == 1
    assert fix.n_beacons >= 4  # the simtwo fan sees all around: at least four of the five beacons
    e = fix.pose - truth
    e[2] = math.atan2(math.sin(e[2]), math.cos(e[2]))
    assert math.hypot(e[0], e[1]) < 0.005 and abs(e[2]) < math.radians(0.5)
    nees = float(e @ np.linalg.solve(fix.cov, e))
    assert nees < CHI2_3_999, f"truth outside the fix's 99.9 % ellipse: NEES {nees:.1f}"


def test_recording_example_writes_accurate_poses_and_a_plot(api_run):
    out = api_run["_work"] / "out" / "api-example"
    png = out / "trajectory.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    poses = bl.read_poses(out / "POSES.csv")
    truth = bl.read_truth(out / "TRUTH.csv")
    n_scans = round(20.0 / bl.lidar_preset("simtwo").scan_period)  # 20 s at 5 Hz
    assert poses["stamp"].size == truth["stamp"].size == n_scans  # one row per scan, in order
    assert np.allclose(poses["stamp"], truth["stamp"], rtol=0, atol=1e-6)  # TRUTH.csv has 9 digits
    assert set(poses) >= {"n_hypotheses", "event"}  # the tracker's extra columns

    result = api_run["result"]
    assert isinstance(result, bl.EvaluationResult)
    assert result.status_counts() == {"ok": n_scans, "ambiguous": 0, "no_fix": 0}
    assert result.n_unmatched == 0
    # Independent of evaluate(): the error recomputed from the two files.
    d = np.hypot(poses["x"] - truth["x"], poses["y"] - truth["y"])
    assert math.isclose(result.position.rmse, float(np.sqrt(np.mean(d * d))), rel_tol=1e-9)
    assert result.position.rmse < 0.003 and result.position.max < 0.01  # measured: 0.94 mm, max 2.7 mm
    assert result.heading.rmse < math.radians(0.5)                      # measured: 0.20 deg
    # Covariance as a promise: the diagonal NEES (the file holds the variances) beyond the 99.9 %
    # quantile in at most 2 of the 100 rows (measured: 0).
    dth = np.arctan2(np.sin(poses["theta"] - truth["theta"]), np.cos(poses["theta"] - truth["theta"]))
    nees = ((poses["x"] - truth["x"]) ** 2 / poses["var_x"] + (poses["y"] - truth["y"]) ** 2 / poses["var_y"]
            + dth ** 2 / poses["var_theta"])
    assert np.isfinite(nees).all() and int(np.sum(nees > CHI2_3_999)) <= 2


def test_public_names_table_is_beaconloc_all():
    text = API_MD.read_text(encoding="utf-8")
    section = text[text.index("## Public names"):]
    documented = re.findall(r"^\| `([^`]+)` \|", section, flags=re.M)
    assert sorted(documented) == sorted(bl.__all__)
    assert len(documented) == len(set(documented))


def test_cli_docs_name_every_option():
    """Every option of every command appears in docs/cli.md (simtwo's may be in docs/simtwo.md)."""
    import typer.main

    from beaconloc.jobs.cli import app

    cli_md = (DOCS / "cli.md").read_text(encoding="utf-8")
    simtwo_md = (DOCS / "simtwo.md").read_text(encoding="utf-8")
    group = typer.main.get_command(app)
    assert set(group.commands) >= {"demo", "thesis", "simulate", "localize", "evaluate", "layout", "simtwo", "x4"}
    missing = []
    for name, cmd in [("", group), *sorted(group.commands.items())]:
        assert f"beaconloc {name}" in cli_md, name
        where = cli_md + simtwo_md if name == "simtwo" else cli_md
        for p in cmd.params:
            for opt in list(p.opts) + list(p.secondary_opts):
                if opt.startswith("--") and opt != "--help" and not re.search(re.escape(opt) + r"(?![\w-])", where):
                    missing.append(f"{name} {opt}")
    assert not missing, f"options not documented: {missing}"


#: Pages written on other branches of the same issue; linked already, present after the merge.
PENDING_PAGES: set = set()


def test_relative_links_resolve():
    broken = []
    for page in [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text(encoding="utf-8")):
            if re.match(r"[a-z]+://", target):
                continue
            path = (page.parent / target).resolve()
            if not path.exists() and path.name not in PENDING_PAGES:
                broken.append(f"{page.relative_to(ROOT)}: {target}")
    assert not broken, broken
