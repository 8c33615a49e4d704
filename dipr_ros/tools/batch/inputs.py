"""The inputs of a batch: what each name on the command line is, expanded from paths, glob
patterns and list files.

An input is a bag (a rosbag2 folder with metadata.yaml or .db3 / .mcap files, or a bare .db3 /
.mcap file), a pair set (a pairs.json, or a dataset folder holding one), or a simulated pair set
('sim:lidar:N[:SEED]', as dipr_eval takes). A list file (.txt, .list, .lst) names inputs one a line,
relative to its own folder (blank lines and lines starting with '#' skipped, globs allowed). A name that
cannot be used becomes an `Input` with its error, so that it fails alone in the report; what a
glob matches that is neither a bag nor a pair set is left out (a glob searches, a name insists).
"""

from __future__ import annotations

import glob
from dataclasses import dataclass
from pathlib import Path

BAG, PAIRS = "bag", "pairs"
LIST_SUFFIXES = (".txt", ".list", ".lst")
STORAGE_SUFFIXES = (".db3", ".mcap")
_MAX_LIST_DEPTH = 8


@dataclass(frozen=True)
class Input:
    """One input: its kind (BAG, PAIRS, or '' when it cannot be used), its path (resolved) or
    simulated spec, the name it was given by, and why it cannot be used."""

    kind: str
    path: str
    given: str
    error: str = ""


@dataclass
class Expansion:
    """The inputs in order (each once) and what was left out on the way."""

    inputs: list
    notes: list


def classify(path: Path) -> tuple[str, Path, str]:
    """(kind, the path the input is known by, error) of one path: a storage file inside a bag
    folder stands for its folder (so that a bag named both ways runs once)."""
    if not path.exists():
        return "", path, f"{path}: not found"
    if path.is_dir():
        if (path / "metadata.yaml").is_file() or any(
            f.suffix in STORAGE_SUFFIXES for f in path.iterdir() if f.is_file()
        ):
            return BAG, path, ""
        if (path / "pairs.json").is_file():
            return PAIRS, path / "pairs.json", ""
        return (
            "",
            path,
            (
                f"{path}: a folder with neither metadata.yaml or .db3 / .mcap files (a bag) nor pairs.json "
                f"(a pair set)"
            ),
        )
    if path.suffix in STORAGE_SUFFIXES:
        parent = path.parent
        return BAG, parent if (parent / "metadata.yaml").is_file() else path, ""
    if path.suffix == ".json":
        return PAIRS, path, ""
    return "", path, f"{path}: neither a bag (.db3 / .mcap, or a folder of them) nor a pairs.json"


def expand(names: list[str], base: Path | None = None) -> Expansion:
    """The inputs that `names` (paths, glob patterns, list files, sim: specs) stand for, each
    once, in the order named."""
    out = Expansion([], [])
    seen: set[str] = set()
    for name in names:
        _expand_one(str(name), base or Path.cwd(), out, seen, 0)
    return out


def _add(inp: Input, out: Expansion, seen: set) -> None:
    if inp.kind and inp.path in seen:
        out.notes.append(f"{inp.given}: named more than once (as {inp.path}); run once")
        return
    seen.add(inp.path)
    out.inputs.append(inp)


def _expand_one(name: str, base: Path, out: Expansion, seen: set, depth: int) -> None:
    if name.startswith("sim:"):
        _add(Input(PAIRS, name, name), out, seen)
        return
    pattern = Path(name).expanduser()
    pattern = pattern if pattern.is_absolute() else base / pattern
    if glob.has_magic(name):
        matches = sorted(glob.glob(str(pattern), recursive=True))
        if not matches:
            _add(Input("", str(pattern), name, f"{name}: the pattern matches nothing"), out, seen)
        for m in matches:
            kind, path, error = classify(Path(m))
            if error:
                out.notes.append(f"{m} (matched by {name}): left out, {error.split(': ', 1)[1]}")
                continue
            _add(Input(kind, str(path.resolve()), m), out, seen)
        return
    if pattern.is_file() and pattern.suffix in LIST_SUFFIXES:
        _expand_list(pattern, name, out, seen, depth)
        return
    kind, path, error = classify(pattern)
    _add(Input(kind, str(path.resolve()) if kind else str(path), name, error), out, seen)


def _expand_list(path: Path, name: str, out: Expansion, seen: set, depth: int) -> None:
    if depth >= _MAX_LIST_DEPTH:
        _add(
            Input("", str(path), name, f"{name}: list files nested more than {_MAX_LIST_DEPTH} deep"),
            out,
            seen,
        )
        return
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        _add(Input("", str(path), name, f"{name}: cannot read the list file ({exc})"), out, seen)
        return
    for line in lines:
        entry = line.strip()
        if entry and not entry.startswith("#"):
            _expand_one(entry, path.parent, out, seen, depth + 1)
