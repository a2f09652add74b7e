"""The test protocol of section 2.4 in numbers, for every command and report that runs or
describes it: N episodes per terrain kind on the terrain seeds S .. S+N-1."""

EPISODES_PER_TERRAIN = 100
# First terrain seed of the test protocol (seeds 1000-1099), for the library and `drs
# evaluate` alike: training draws its terrains from the trial's seed (0) onwards.
EVALUATION_SEED = 1000


def seed_range(seed: int = EVALUATION_SEED, episodes: int = EPISODES_PER_TERRAIN) -> str:
    """The terrain seeds of an evaluation as people read them: "1000-1099"."""
    return f"{seed}-{seed + episodes - 1}"
