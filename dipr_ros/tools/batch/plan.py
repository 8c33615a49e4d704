"""The tasks of a batch: one per bag (a consecutive replay is sequential within its bag), one per
chunk of a pair set, each with the folder it publishes, its fingerprint and its weight.

Output folders under --out: a bag's replay outputs in `<name>/` (as dipr_replay writes them), a
pair set's chunks in `<name>/chunks/chunk_NNNN/` and, once every chunk is done, its dipr_eval
report `<name>/eval.json`. `<name>` is the bag's or the set's folder name; inputs that share a name
get a short hash of their path appended (the same every run, so --resume finds them).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from ... import __version__
from ...core.errors import DiprError
from ...io.pairs import outline_pairs
from ..replay.options import ReplayOptions
from .inputs import BAG, PAIRS, Input

CHUNKS = "chunks"
EVAL_FILE = "eval.json"


@dataclass(frozen=True)
class Settings:
    """How the tasks register: `replay` (the dipr_replay options of every bag, its bag and output
    filled in per task) and the dipr_eval settings of the pair sets."""

    replay: ReplayOptions | None = None
    preset: str | None = None  # pair sets: None = by each pair's benchmark, as dipr_eval
    overrides: dict = field(default_factory=dict)
    repeat: int = 1
    threads: int = 1
    pin: bool = True

    def options_of(self, kind: str) -> dict:
        """What the results of a `kind` task depend on besides its input (the fingerprint)."""
        if kind == BAG:
            o = dataclasses.asdict(self.replay)
            for k in ("bag", "out", "progress", "overwrite"):
                o.pop(k)
            return o
        return {"preset": self.preset, "overrides": self.overrides, "repeat": self.repeat}


@dataclass(frozen=True)
class Task:
    """One unit of work for a worker."""

    id: str  # unique: the input's name, and '/chunk_NNNN' for a chunk
    kind: str  # BAG or PAIRS
    input: str  # the bag's path, or the pair set's pairs.json / sim: spec
    name: str  # the input's folder under --out
    out_root: str  # --out
    final: str  # the folder this task publishes
    fingerprint: str
    weight: int  # bytes of input data it reads (for the ETA)
    settings: Settings
    pairs: tuple | None = None  # a chunk's pair indices [start, stop)


@dataclass
class InputPlan:
    """An input and its tasks (none when it cannot be used: `error` says why)."""

    input: Input
    name: str
    tasks: list
    error: str = ""
    fingerprint: str = ""  # of the whole input (a pair set's eval.json)
    dataset: str = ""  # a pair set's name


def _digest(data) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:20]


def _files_of(path: Path) -> list:
    """(name, size, mtime) of the files of a bag (its folder or its storage file)."""
    files = sorted(f for f in path.iterdir() if f.is_file()) if path.is_dir() else [path]
    out = []
    for f in files:
        st = f.stat()
        out.append((f.name, st.st_size, st.st_mtime_ns))
    return out


def base_name(inp: Input) -> str:
    """The folder name an input's outputs get (before names that clash are told apart)."""
    if inp.path.startswith("sim:"):
        raw = inp.path.replace(":", "_")
    else:
        p = Path(inp.path)
        if inp.kind == PAIRS:
            raw = p.parent.name if p.name == "pairs.json" else p.stem
        else:
            raw = p.name if p.is_dir() else p.stem
    return re.sub(r"[^A-Za-z0-9._-]+", "_", raw).strip("._") or "input"


def unique_names(inputs: list) -> list[str]:
    """A distinct folder name per input: names that clash get a hash of the input's path."""
    names = [base_name(i) for i in inputs]
    counts = {n: names.count(n) for n in names}
    return [
        n if counts[n] == 1 else f"{n}_{hashlib.sha1(i.path.encode()).hexdigest()[:8]}"
        for n, i in zip(names, inputs)
    ]


def plan(inputs: list, settings: Settings, out_root: Path, chunk_size: int) -> list[InputPlan]:
    """The plan of every input, in order; an input that cannot be planned (missing, unreadable
    pairs.json) has its error and no tasks."""
    plans = []
    for inp, name in zip(inputs, unique_names(inputs)):
        if inp.error:
            plans.append(InputPlan(inp, name, [], inp.error))
            continue
        try:
            plans.append(
                _plan_bag(inp, name, settings, out_root)
                if inp.kind == BAG
                else _plan_pairs(inp, name, settings, out_root, chunk_size)
            )
        except (DiprError, OSError) as exc:
            plans.append(InputPlan(inp, name, [], str(exc)))
    return plans


def _plan_bag(inp: Input, name: str, settings: Settings, out_root: Path) -> InputPlan:
    files = _files_of(Path(inp.path))
    fp = _digest({"v": __version__, "input": inp.path, "files": files, "options": settings.options_of(BAG)})
    task = Task(
        id=name,
        kind=BAG,
        input=inp.path,
        name=name,
        out_root=str(out_root),
        final=str(out_root / name),
        fingerprint=fp,
        weight=sum(f[1] for f in files),
        settings=settings,
    )
    return InputPlan(inp, name, [task], fingerprint=fp)


def _plan_pairs(inp: Input, name: str, settings: Settings, out_root: Path, chunk_size: int) -> InputPlan:
    if inp.path.startswith("sim:"):
        n, dataset, clouds, files = _sim_outline(inp.path)
    else:
        outline = outline_pairs(inp.path)
        n, dataset, clouds = len(outline), outline.name, outline.clouds
        files = [(inp.path, Path(inp.path).stat().st_size, Path(inp.path).stat().st_mtime_ns)]
    if n == 0:
        raise DiprError(f"{inp.path}: holds no pairs")
    options = settings.options_of(PAIRS)
    whole = _digest({"v": __version__, "input": inp.path, "files": files, "options": options, "n": n})
    tasks = []
    for k, start in enumerate(range(0, n, max(1, chunk_size))):
        stop = min(n, start + chunk_size)
        cid = f"{name}/chunk_{k:04d}"
        tasks.append(
            Task(
                id=cid,
                kind=PAIRS,
                input=inp.path,
                name=name,
                out_root=str(out_root),
                final=str(out_root / name / CHUNKS / f"chunk_{k:04d}"),
                fingerprint=_digest({"set": whole, "pairs": [start, stop]}),
                weight=sum(_size(c) for pair in clouds[start:stop] for c in pair) or (stop - start),
                settings=settings,
                pairs=(start, stop),
            )
        )
    return InputPlan(inp, name, tasks, fingerprint=whole, dataset=dataset)


def _size(path) -> int:
    try:
        return Path(path).stat().st_size
    except OSError:
        return 0


def _sim_outline(spec: str) -> tuple:
    """(pairs, dataset name, clouds, files) of a sim: spec, checked as dipr_eval checks it."""
    parts = spec.split(":")
    if (
        len(parts) not in (3, 4)
        or parts[1] not in ("lidar", "rgbd")
        or not all(p.isdigit() for p in parts[2:])
    ):
        raise DiprError(f"{spec!r}: expected sim:lidar:N[:SEED] or sim:rgbd:N[:SEED]")
    return int(parts[2]), f"sim_{parts[1]}", [[] for _ in range(int(parts[2]))], [spec]
