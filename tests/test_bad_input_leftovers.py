"""Bad input, the leftovers: a corrupt MCAP chunk, a failed run's POSES.csv, a simulation too long to
hold, duplicate stamps in evaluate, a --path outside the field."""

import numpy as np
import pytest
from typer.testing import CliRunner

from beaconloc.io.formats import PosesWriter, read_poses
from beaconloc.io.recording import RecordingError
from beaconloc.io.sources import read_recording
from beaconloc.jobs.cli import app
from beaconloc.jobs.evaluate import evaluate
from beaconloc.model.maps import load_map
from beaconloc.sim.simulate import (
    SimulationSpec,
    check_size,
    make_lidar,
    run_spec,
    write_recording,
)

runner = CliRunner()
M = "robot-at-factory-lite"


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    d = tmp_path_factory.mktemp("leftovers")
    sim = run_spec(SimulationSpec(map=load_map(M), lidar=make_lidar("simtwo"), seconds=40.0, seed=4))
    write_recording(sim, d / "rec")
    sim.write_truth_csv(d / "TRUTH.csv")
    return d


def _error_line(res) -> str:
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    return res.output


def test_our_recordings_carry_crcs_and_a_flipped_byte_is_reported_with_the_scan(rec):
    from mcap.reader import make_reader

    f = next((rec / "rec").glob("*.mcap"))
    with open(f, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    assert len(chunks) >= 3
    data = bytearray(f.read_bytes())
    last = chunks[len(chunks) // 2]  # a chunk in the middle: scans before it read
    data[last.chunk_start_offset + last.chunk_length // 2] ^= 0x10  # one bit, inside the last chunk's messages
    bad = rec / "flipped.mcap"
    bad.write_bytes(bytes(data))
    n_good = sum(1 for _ in read_recording(rec / "rec").scans())
    src = read_recording(bad)  # the first chunk is intact: it opens
    with pytest.raises(RecordingError, match=r"after message \d+ .*checksum does not match"):
        sum(1 for _ in src.scans())
    res = runner.invoke(app, ["localize", str(bad), "--map", M, "--out", str(rec / "p.csv")])
    out = _error_line(res)
    assert "Chunk checksum mismatch" in out and "after message" in out
    k = int(out.split("after message ")[1].split()[0])
    assert 0 < k < n_good
    assert not (rec / "p.csv").exists()  # nothing that looks like a result


def test_a_failed_run_leaves_no_poses_file_and_keeps_an_old_one(tmp_path):
    out = tmp_path / "POSES.csv"
    with pytest.raises(RuntimeError):
        with PosesWriter(out) as w:
            w.write(0.0, 0, 0, 0, 1e-6, 1e-6, 1e-6, 3, "ok")
            raise RuntimeError("the localizer failed")
    assert not out.exists() and list(tmp_path.iterdir()) == []
    with PosesWriter(out) as w:
        w.write(0.0, 1, 2, 0, 1e-6, 1e-6, 1e-6, 3, "ok")
        assert not out.exists()  # rows go to the partial file until the writer closes
    assert read_poses(out)["x"].tolist() == [1.0]
    with pytest.raises(RuntimeError):
        with PosesWriter(out) as w:
            w.write(0.0, 5, 5, 0, 1e-6, 1e-6, 1e-6, 3, "ok")
            raise RuntimeError("again")
    assert read_poses(out)["x"].tolist() == [1.0]  # the complete file of before is untouched


def test_a_live_log_shows_rows_as_they_come(tmp_path):
    out = tmp_path / "live.csv"
    w = PosesWriter(out, atomic=False)
    w.write(0.0, 1, 2, 0, 1e-6, 1e-6, 1e-6, 3, "ok")
    assert read_poses(out)["x"].tolist() == [1.0]
    w.close()


def test_a_simulation_too_long_to_hold_is_an_error(tmp_path):
    res = runner.invoke(app, ["simulate", "--map", M, "--seconds", "1e9", "--out", str(tmp_path / "r")])
    out = _error_line(res)
    assert "--seconds 1e+09" in out and "at most" in out and "in memory" in out
    assert not (tmp_path / "r").exists()
    check_size(SimulationSpec(map=load_map(M), lidar=make_lidar("simtwo"), seconds=3600.0))  # an hour is fine


def test_a_path_outside_the_field_is_an_error(tmp_path):
    p = tmp_path / "path.csv"
    p.write_text("x,y\n0,0\n0.5,0.2\n3.0,0.2\n")
    res = runner.invoke(app, ["simulate", "--map", M, "--scenario", "path", "--path", str(p), "--out",
                              str(tmp_path / "r")])
    out = _error_line(res)
    assert "point 3 (3, 0.2) is outside the field of map 'robot-at-factory-lite'" in out


def test_duplicate_stamps_in_evaluate_are_errors(rec, tmp_path):
    res = runner.invoke(app, ["localize", str(rec / "rec"), "--map", M, "--out", str(tmp_path / "p.csv")])
    assert res.exit_code == 0, res.output
    lines = (tmp_path / "p.csv").read_text().splitlines()
    (tmp_path / "dup.csv").write_text("\n".join(lines[:3] + [lines[2]] + lines[3:]) + "\n")
    with pytest.raises(ValueError, match=r"poses: stamp .* appears 2 times \(rows 2, 3\)"):
        evaluate(tmp_path / "dup.csv", rec / "TRUTH.csv")
    res = runner.invoke(app, ["evaluate", str(tmp_path / "dup.csv"), "--truth", str(rec / "TRUTH.csv")])
    assert "appears 2 times" in _error_line(res)
    truth = np.loadtxt(rec / "TRUTH.csv", delimiter=",", skiprows=1)
    t2 = np.vstack([truth[:2], truth[1:2], truth[2:]])
    with pytest.raises(ValueError, match=r"truth: stamp .* appears twice \(rows 2 and 3\)"):
        evaluate(tmp_path / "p.csv", t2)
