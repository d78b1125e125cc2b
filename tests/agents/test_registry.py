"""The algorithm registry: every entry points at a real agent, config and training loop whose signature
takes what the entry says it needs, listing the algorithms loads no torch, and one new entry is all it
takes for `racelab train`'s plumbing to know an algorithm."""
import inspect
import subprocess
import sys
from dataclasses import fields

import pytest

from racelab.agents import registry
from racelab.agents.base import Agent
from racelab.agents.registry import ALGORITHMS, Algorithm
from racelab.experiments import training


@pytest.mark.parametrize("name", list(ALGORITHMS))
def test_each_entry_names_an_agent_a_config_and_a_training_loop_that_take_what_it_needs(name):
    entry = ALGORITHMS[name]
    agent, config = entry.agent_class, entry.make_config()
    assert issubclass(agent, Agent) and isinstance(agent.kind, str)  # one base: save, load, resume state, checks
    assert agent.CONFIG is type(config)
    assert type(config).__name__ == entry.config
    if entry.variant:
        assert config.variant == entry.variant
    parameters = list(inspect.signature(entry.train).parameters)
    assert parameters[0] == ("make_env" if entry.on_policy else "env")
    assert ("demonstrations" in parameters) >= entry.demonstrations
    assert ("prefill_policy" in parameters) == entry.prefill
    if entry.prefill:
        assert "learning_starts" in {f.name for f in fields(config)}  # what the prefill lasts


def test_the_registry_knows_the_checkpoint_kinds_and_config_classes():
    assert set(registry.agent_classes()) == {"sac", "td3", "ppo", "dqn", "dreamer"}
    users = {cls.__name__: names for cls, names in registry.config_classes().items()}
    assert users["SACConfig"] == ["sac", "sacfd", "sacbc", "sac_lambda", "sac_d"] and users["PPOConfig"] == ["ppo"]


def test_an_unknown_or_repeated_name_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown algorithm 'a2c'; valid: sac, sacfd"):
        registry.algorithm("a2c")
    with pytest.raises(ValueError, match="'td3' is already registered"):
        registry.register(Algorithm("td3", "racelab.agents.td3", "TD3", "TD3Config"))


def test_listing_the_algorithms_loads_no_torch():
    code = ("import sys; from racelab.agents.registry import ALGORITHMS; names = list(ALGORITHMS); "
            "sys.exit('torch' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_one_new_entry_is_an_algorithm_train_knows(monkeypatch, tmp_path):
    """A TD3 registered under another name trains, records and loads through `train_run` unchanged."""
    monkeypatch.setitem(ALGORITHMS, "td3_copy", Algorithm("td3_copy", "racelab.agents.td3", "TD3", "TD3Config"))
    assert training.agent_config("td3_copy", {"hidden": (8, 8)}).hidden == (8, 8)
    with pytest.raises(ValueError, match="td3_copy has no option --lam"):
        training.agent_config("td3_copy", {"lam": 1.0})
    record = training.train_run("td3_copy", "racelab/F1Tenth-v0", "ciirc", 60, 0, tmp_path / "run", progress=False,
                                hidden=(8, 8), batch_size=8, learning_starts=40)
    assert record["algorithm"] == "td3_copy" and type(training.load_agent(tmp_path / "run" / "model.pt")).__name__ == "TD3"
