"""The experiment file format (tuning/experiment_file.py): YAML anchors and merges, and
`--set` overrides."""

import pathlib

from tuning import experiment_file

THESIS = pathlib.Path(__file__).parent.parent / "experiments" / "thesis.yaml"


def test_overrides_default_to_config_and_parse_yaml_values():
    entry = experiment_file.load_file(THESIS)["exp6"]
    resolved = experiment_file.apply_overrides(
        entry,
        [
            "lr=1e-4",
            "env_config.penalty=static",
            "stop.training_iteration=7",
            "_model_config.fcnet_hiddens=[64, 64]",
        ],
    )
    assert resolved["config"]["lr"] == 1e-4
    assert resolved["config"]["env_config"]["penalty"] == "static"
    assert resolved["stop"]["training_iteration"] == 7
    assert resolved["config"]["_model_config"]["fcnet_hiddens"] == [64, 64]
    assert entry["config"]["lr"] == 0.00005  # the loaded entry is untouched


def test_anchors_and_merge_keys_are_still_fine():
    entries = experiment_file.load_file(THESIS)  # x- anchors, <<: merges
    assert entries["exp6"]["config"]["lr"] == 0.00005
