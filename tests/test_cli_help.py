"""`drs --help` of every command: every positional and option explains itself, and each
default is shown one way, "(default: X)", once."""

import argparse
import re

from analysis.cli import build_parser


def _parsers(parser: argparse.ArgumentParser, name: str = "drs"):
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for command, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {command}")


def test_every_argument_of_every_command_has_help_and_one_default():
    commands = dict(_parsers(build_parser()))
    assert {"drs run", "drs evaluate", "drs plot seeds", "drs curve", "drs critic"} <= set(commands)
    for name, parser in commands.items():
        for action in parser._actions:
            if isinstance(
                action, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)
            ):
                continue
            assert action.help, f"{name}: {action.dest} has no help"
        text = parser.format_help()
        for entry in re.split(r"\n  (?=-|\w)", text):
            assert entry.count("(default") <= 1, (name, entry)
        assert not re.search(r"\((?:\d+|comparison|seeds)\)", text), (name, text)  # old default forms
        assert "(default: None)" not in text and "(default: False)" not in text, name


def test_validate_only_says_what_it_selects():
    validate = dict(_parsers(build_parser()))["drs validate"].format_help()
    assert "only this experiment" in validate and "run only" not in validate
