"""Runs started with earlier versions of this project can still be resumed."""

import pathlib
import pickle

import pytest

# pickle.dumps of the EntropyConvergenceStopper(window=3, threshold=0.025) of commit
# 1c033cd after three entropies of 2.0, when it was about to stop the trial: what the
# tuner.pkl of a run started then holds.
OLD_STOPPER = (
    b"\x80\x05\x95\xa8\x00\x00\x00\x00\x00\x00\x00\x8c\x0ftuning.stoppers\x94\x8c\x19"
    b"EntropyConvergenceStopper\x94\x93\x94)\x81\x94}\x94(\x8c\x06window\x94K\x03\x8c\t"
    b"threshold\x94G?\x99\x99\x99\x99\x99\x99\x9a\x8c\tentropies\x94}\x94\x8c\x01t\x94\x8c"
    b"\x0bcollections\x94\x8c\x05deque\x94\x93\x94)K\x03\x86\x94R\x94(G@\x00\x00\x00\x00"
    b"\x00\x00\x00G@\x00\x00\x00\x00\x00\x00\x00G@\x00\x00\x00\x00\x00\x00\x00esub."
)


def test_an_old_runs_entropy_stopper_loads_and_no_longer_ends_the_run_at_algorithm_4():
    stopper = pickle.loads(OLD_STOPPER)  # raised AttributeError once the class was renamed
    assert not stopper("t", {"learners": {"default_policy": {"entropy": 2.0}}})
    assert not stopper.stop_all()


COMMITTED_CHECKPOINTS = sorted(pathlib.Path(__file__).parent.parent.glob("results/*/checkpoint_*"))


@pytest.mark.parametrize(
    "checkpoint", COMMITTED_CHECKPOINTS, ids=lambda path: f"{path.parent.name}/{path.name}"
)
def test_every_committed_checkpoint_still_loads(checkpoint):
    """Every pickle in it unpickles (the classes it names, tuning.learner's, tuning.model's,
    tuning.sampler's and tuning.callbacks', are where it says), and its config is readable."""
    from envs import ENV_ID
    from tuning.checkpoints import checkpoint_config, validate_checkpoint

    validate_checkpoint(checkpoint)
    assert checkpoint_config(checkpoint)["env"] == ENV_ID
