"""Resuming training: a run stopped part-way and resumed is the run never stopped, bit for bit."""
import csv

import gymnasium as gym
import pytest
import torch

from racelab.agents.sac import LOSS_COLUMNS, train


class Crash(Exception):
    pass


def rows_without_wall(path):
    return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(open(path))]


def weights(agent):
    return [p.detach().clone() for net in ("actor", "q1", "q2", "q1_target", "q2_target") for p in
            getattr(agent, net).parameters()] + [agent.log_alpha.detach().clone()]


@pytest.mark.parametrize("variant", ["sac", "sac_lambda"])
def test_a_run_crashed_part_way_and_resumed_equals_the_uninterrupted_run(tmp_path, variant, demos, tiny_config,
                                                                         tensorboard_scalars):
    config = tiny_config(variant=variant, learning_starts=150)
    common = dict(config=config, total_steps=800, seed=5, demonstrations=demos, progress=False, resume_every=200)
    whole, history = train(gym.make("Pendulum-v1"), log_csv=tmp_path / "whole" / "log.csv",
                           resume_file=tmp_path / "whole" / "resume.pt", **common)

    def crash_at_step_600(agent, row):  # after the log row of step 600 is written, before its checkpoint
        if row["env_step"] == 600:
            raise Crash
    resume = tmp_path / "cut" / "resume.pt"
    with pytest.raises(Crash):
        train(gym.make("Pendulum-v1"), log_csv=tmp_path / "cut" / "log.csv", resume_file=resume,
              callback=crash_at_step_600, **common)
    assert resume.exists() and len(rows_without_wall(tmp_path / "cut" / "log.csv")) == 3  # rows of steps 200-600
    extra = {"mine": 0}
    resumed, resumed_history = train(gym.make("Pendulum-v1"), log_csv=tmp_path / "cut" / "log.csv",
                                     resume_file=resume, resume_extra=extra, **common)

    assert rows_without_wall(tmp_path / "cut" / "log.csv") == rows_without_wall(tmp_path / "whole" / "log.csv")
    assert [r["env_step"] for r in resumed_history] == [200, 400, 600, 800] == [r["env_step"] for r in history]
    losses = (tmp_path / "cut" / "losses.csv").read_text()
    assert losses == (tmp_path / "whole" / "losses.csv").read_text()
    assert losses.splitlines()[0] == ",".join(LOSS_COLUMNS) and len(losses.splitlines()) == 5
    assert all(torch.equal(a, b) for a, b in zip(weights(whole), weights(resumed)))
    assert whole.eta == resumed.eta and whole.n_updates == resumed.n_updates == 650
    assert extra == {}  # refilled from the checkpoint (this run's callback state: none)
    # TensorBoard shows the same curves: the rows of step 600 written before the crash are purged on resume
    events = tensorboard_scalars(tmp_path / "cut")
    assert events == tensorboard_scalars(tmp_path / "whole")
    assert [step for step, _ in events["episode/return"]] == [200, 400, 600, 800]
    assert [v for _, v in events["episode/return"]] == pytest.approx([r["return"] for r in history], rel=1e-6)
    assert len(events["loss/loss_q"]) == 4 and ("loss/loss_disc" in events) == (variant == "sac_lambda")


def test_a_resume_checkpoint_of_another_seed_or_a_broken_file_is_refused(tmp_path, tiny_config):
    resume = tmp_path / "resume.pt"
    train(gym.make("Pendulum-v1"), tiny_config(learning_starts=100), total_steps=400, seed=0, progress=False,
          resume_file=resume, resume_every=200)
    with pytest.raises(ValueError, match="resume.pt is of seed 0, not 1"):
        train(gym.make("Pendulum-v1"), tiny_config(learning_starts=100), total_steps=400, seed=1, progress=False,
              resume_file=resume)
    resume.write_bytes(resume.read_bytes()[:100])
    with pytest.raises(ValueError, match="resume.pt cannot be read"):
        train(gym.make("Pendulum-v1"), tiny_config(learning_starts=100), total_steps=400, seed=0, progress=False,
              resume_file=resume)


def test_a_flipped_byte_in_a_saved_checkpoints_weights_is_refused_by_name(tmp_path):
    """save_checkpoint records a checksum of the content; a byte changed in a tensor's record is refused."""
    import zipfile

    from racelab.agents.common import load_checkpoint, save_checkpoint

    path = save_checkpoint(tmp_path / "m.pt", "sac", {}, {"actor": {"w": torch.arange(64, dtype=torch.float32)}})
    assert torch.equal(load_checkpoint(path, "sac")["state_dicts"]["actor"]["w"], torch.arange(64, dtype=torch.float32))
    with zipfile.ZipFile(path) as archive:
        record = next(i for i in archive.infolist() if i.filename.endswith("/data/0"))
    raw = bytearray(path.read_bytes())
    with open(path, "rb") as fh:  # the record's data starts after its local header (stored, not compressed)
        fh.seek(record.header_offset + 26)
        name_length, extra_length = int.from_bytes(fh.read(2), "little"), int.from_bytes(fh.read(2), "little")
    start = record.header_offset + 30 + name_length + extra_length
    raw[start + 9] ^= 0x01
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=r"m\.pt does not match the checksum it was saved with"):
        load_checkpoint(path, "sac")
