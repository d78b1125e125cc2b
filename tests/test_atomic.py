"""racelab.atomic: a write cut short leaves the previous file whole, and no stray temporary."""
import json

import pytest

from racelab.atomic import append_line, atomic_write, remove_temporaries, truncate, write_json


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = write_json(tmp_path / "eval.json", {"laps": 20})
    with pytest.raises(RuntimeError):
        with atomic_write(path) as fh:
            fh.write('{"laps": ')
            raise RuntimeError("killed mid-write")
    assert json.loads(path.read_text()) == {"laps": 20} and list(tmp_path.iterdir()) == [path]


def test_appended_lines_can_be_cut_back_to_a_recorded_offset(tmp_path):
    path = tmp_path / "log.csv"
    path.write_text("step\n")
    offset = append_line(path, "1")
    append_line(path, "2")
    truncate(path, offset)
    assert path.read_text() == "step\n1\n"
    (tmp_path / ".model.pt.123-4.tmp").write_bytes(b"half")
    assert [p.name for p in remove_temporaries(tmp_path)] == [".model.pt.123-4.tmp"]


def test_a_run_directory_held_by_one_process_is_refused_to_another(tmp_path, capsys):
    import subprocess
    import sys

    from racelab import cli
    from racelab.atomic import run_lock

    out = tmp_path / "run"
    held = ("import sys, time\nfrom racelab.atomic import run_lock\nwith run_lock(sys.argv[1]):\n"
            "    print('held', flush=True)\n    time.sleep(60)\n")
    other = subprocess.Popen([sys.executable, "-c", held, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert other.stdout.readline().strip() == "held"
        code = cli.main(["train", "td3", "--env", "racelab/F1Tenth-v0", "--track", "columbia", "--steps", "10",
                         "--seed", "0", "--out", str(out)])
        assert code == 2 and f"is being written by another process (pid {other.pid}," in capsys.readouterr().err
        assert not out.exists()  # nothing written
    finally:
        other.kill()
        other.wait()
    with run_lock(out):  # the killed holder left no stale lock
        pass
