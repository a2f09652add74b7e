"""The Ray this project is pinned to, and the one check that the running Ray is it.

The files of RAY_INTERNALS reach into Ray's internals: private names (TuneController's
failure handling, Tune's experiment state and checkpoint manager, RLlib's learner and env
runner methods), the order of RLlib's minibatch loop, Tune's signal handling. A minor Ray
release changes these without notice, so a Ray other than the pinned one gets one warning
naming the pin and these files, as soon as drs imports tuning/cluster.py (every command
that starts or joins Ray)."""

import warnings
from importlib import metadata

PINNED = "2.61.0"  # pyproject.toml's train extra: ray[rllib,tune]==
RAY_INTERNALS = (
    "tuning/carry.py",
    "tuning/cluster.py",
    "tuning/interrupt.py",
    "tuning/learner.py",
    "tuning/loggers.py",
    "tuning/resume.py",
    "tuning/retries.py",
    "tuning/sampler.py",
    "tuning/synchronous_pbt.py",
)


class RayVersionWarning(UserWarning):
    """The running Ray is not the one this project is pinned to."""


def check(running: str | None = None) -> None:
    """Warn where `running` (default: the installed Ray's version) is not PINNED."""
    if running is None:
        try:
            running = metadata.version("ray")
        except metadata.PackageNotFoundError:
            return  # no Ray: whatever needs it says so
    if running != PINNED:
        warnings.warn(
            f"drs is pinned to Ray {PINNED}, this is Ray {running}: {', '.join(RAY_INTERNALS)} use Ray's "
            f"internals and may fail or compute otherwise; install ray[rllib,tune]=={PINNED}",
            RayVersionWarning,
            stacklevel=2,
        )


check()
