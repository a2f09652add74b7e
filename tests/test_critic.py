"""`drs critic` tells a collapsed critic from a working one (the two committed examples:
torch's default initial weights, and RLlib 2021's normc, both with PPO2 clipping)."""

import pathlib

from analysis import cli
from analysis.critic import critic_statistics

RESULTS = pathlib.Path(__file__).parent.parent / "results"


def test_the_collapsed_critic_predicts_one_value_for_every_state():
    stats = critic_statistics(RESULTS / "ablation_torch_init" / "checkpoint_000003", episodes=2)
    assert stats["states"] > 50
    assert stats["value_std"] < 1e-3 and stats["saturated_share"] > 0.99


def test_the_normc_critic_tells_states_apart():
    stats = critic_statistics(RESULTS / "qddot_per_step" / "checkpoint_000024", episodes=1)
    # Orders of magnitude above the collapsed critic's std of < 1e-3. The episode, and with it
    # these numbers, differ between CPUs (an Intel VM: range above 100; an AMD one: 96, std 8.8).
    assert stats["value_std"] > 1.0 and stats["value_max"] - stats["value_min"] > 20.0


def test_drs_critic_prints_one_line_per_checkpoint_and_rejects_bad_input(tmp_path, capsys):
    assert (
        cli.main(["critic", str(RESULTS / "ablation_torch_init" / "checkpoint_000003"), "--episodes", "1"])
        == 0
    )
    assert "std 0.0000" in capsys.readouterr().out
    assert cli.main(["critic", str(tmp_path)]) == 2
    assert cli.main(["critic", str(tmp_path), "--episodes", "0"]) == 2
