"""The experiment file's format: YAML in RLlib/Tune's experiment layout, read into plain
entries (tuning/experiment.py makes and checks an Experiment of each).

A file maps experiment names to entries {run, env, stop, config, checkpoint_config, ...};
top-level keys starting with `x-` hold shared, anchored parts and are not experiments. An
entry may start from an entry of another file with `base: FILE:NAME` (FILE relative to
this one): the base is deep-merged under the entry. `--set KEY=VALUE` overrides apply to
an entry before it is checked.
"""

import pathlib
import re
from typing import Any

import yaml

from tuning.checks import closest
from tuning.errors import ConfigError
from tuning.experiment import ENTRY_KEYS, copy_entry

MAX_ALIASES = 200  # YAML aliases per document: a few anchors are normal, thousands a bomb


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, reading 1e-4 as a float (YAML 1.1 wants 1.0e-4), refusing a
    key given twice in one mapping (PyYAML keeps the last silently) and documents with
    more than MAX_ALIASES aliases (a few hundred bytes of nested aliases expand to
    gigabytes when the entries are copied)."""

    aliases = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            self.aliases += 1
            if self.aliases > MAX_ALIASES:
                raise yaml.YAMLError(f"more than {MAX_ALIASES} aliases (*name) in one document")
        return super().compose_node(parent, index)

    def construct_mapping(self, node: Any, deep: bool = False) -> dict:
        seen: set = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # <<: *anchor may repeat keys
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
            except TypeError:  # an unhashable key: PyYAML's own constructor reports it
                continue
            if duplicate:
                mark = key_node.start_mark
                raise yaml.YAMLError(
                    f"key {key!r} given twice (line {mark.line + 1}, column {mark.column + 1})"
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


MAX_EXPANDED_NODES = 100_000  # values in a document once its aliases are expanded
MAX_DEPTH = 32  # levels of nesting; an experiment file needs five


def parse_yaml(text: str) -> Any:
    """The document, refused when its aliases expand it past MAX_EXPANDED_NODES values
    (nested aliases share objects in memory but grow exponentially when copied) or when it
    nests deeper than MAX_DEPTH (every reader of it recurses)."""
    try:
        document = yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: safe
    except RecursionError:
        raise yaml.YAMLError(f"nested deeper than {MAX_DEPTH} levels") from None
    pending, count = [(document, 0)], 0
    while pending:
        node, depth = pending.pop()
        count += 1
        if count > MAX_EXPANDED_NODES:
            raise yaml.YAMLError(f"more than {MAX_EXPANDED_NODES} values once its aliases are expanded")
        if depth > MAX_DEPTH:
            raise yaml.YAMLError(f"nested deeper than {MAX_DEPTH} levels")
        if isinstance(node, dict):
            pending.extend((child, depth + 1) for child in node.values())
        elif isinstance(node, list):
            pending.extend((child, depth + 1) for child in node)
    return document


# --- Loading ---------------------------------------------------------------------------
def load_file(path: str | pathlib.Path) -> dict[str, dict]:
    """The experiments of a YAML file, name -> entry (the `x-` keys removed)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such experiment file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise ConfigError(
            f"{path}: not a UTF-8 text file (byte {error.start}): is it the YAML file?"
        ) from None
    if "\x00" in text:
        raise ConfigError(f"{path}: a binary file, not YAML")
    try:
        document = parse_yaml(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        raise ConfigError(f"{path}: malformed YAML{where}: {problem}") from None
    if not isinstance(document, dict):
        raise ConfigError(f"{path}: expected a mapping of experiment names to entries")
    experiments = {str(name): entry for name, entry in document.items() if not str(name).startswith("x-")}
    if not experiments:
        raise ConfigError(f"{path}: no experiments (top-level keys other than x-...)")
    for name, entry in experiments.items():
        if not isinstance(entry, dict):
            raise ConfigError(f"{path}: experiment {name!r} must be a mapping, got {type(entry).__name__}")
        if "base" in entry:
            experiments[name] = _merge(_load_base(path, name, entry.pop("base")), entry)
    return experiments


def _load_base(path: pathlib.Path, name: str, reference: Any) -> dict:
    file_part, sep, entry_name = str(reference).rpartition(":")
    if not sep or not file_part or not entry_name:
        raise ConfigError(f"{path}: experiment {name!r}: base must be FILE:NAME, got {reference!r}")
    base_path = (path.parent / file_part).resolve()
    if base_path == path.resolve():
        raise ConfigError(f"{path}: experiment {name!r}: base must name another file")
    return copy_entry(select(load_file(base_path), [entry_name])[entry_name])


def _merge(base: dict, update: dict) -> dict:
    merged = dict(base)
    for key, value in update.items():
        merged[key] = (
            _merge(merged[key], value)
            if isinstance(value, dict) and isinstance(merged.get(key), dict)
            else value
        )
    return merged


def select(experiments: dict[str, dict], only: list[str] | None) -> dict[str, dict]:
    if not only:
        return experiments
    for name in only:
        if name not in experiments:
            raise ConfigError(
                f"no experiment {name!r}{closest(name, list(experiments))}; "
                f"this file has: {', '.join(experiments)}"
            )
    return {name: experiments[name] for name in only}


# --- Overrides -------------------------------------------------------------------------
def _shown(text: str, limit: int = 80) -> str:
    """`text` for an error line, cut to `limit` characters."""
    return repr(text if len(text) <= limit else text[:limit] + "...")


def parse_override(text: str) -> tuple[list[str], Any]:
    """`--set KEY=VALUE`: KEY is a dotted path; VALUE is parsed as a YAML scalar or list."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip() or any(not part for part in key.strip().split(".")):
        raise ConfigError(f"--set {_shown(text)}: expected KEY=VALUE, e.g. --set lr=0.0001")
    try:
        value = parse_yaml(raw) if raw.strip() else None
    except yaml.YAMLError as error:
        raise ConfigError(
            f"--set {_shown(text)}: cannot parse the value ({str(error).splitlines()[0]})"
        ) from None
    if raw.strip() and value is None and raw.strip() not in ("null", "~"):
        raise ConfigError(f"--set {_shown(text)}: cannot parse the value {_shown(raw)}")
    return key.strip().split("."), value


def apply_overrides(entry: dict, overrides: list[str]) -> dict:
    """A copy of the entry with `--set` overrides applied. A path whose first part is not
    an entry key (run, stop, config, ...) is taken as relative to `config`."""
    entry = copy_entry(entry)
    for text in overrides:
        path, value = parse_override(text)
        if path[0] not in ENTRY_KEYS:
            path = ["config", *path]
        node = entry
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {text!r}: {part!r} is not a mapping")
            node = child
        node[path[-1]] = value
    return entry
