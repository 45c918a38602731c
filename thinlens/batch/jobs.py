"""A batch's jobs: one scene and one target image each, from a CSV or JSONL manifest.

A manifest row has ``scene`` and ``target`` (paths; relative ones are taken
from the manifest's folder, so a manifest travels with its images) and
optionally ``id`` (default: the target's file stem), ``init``
(focus_dist, defocus_angle: ``"F,A"`` in CSV, ``[F, A]`` in JSONL; empty: the
blind search), ``precision`` (passed to :func:`thinlens.fit` only where
given), ``mask`` (an image or ``.npy``; pixels > 0.5 of its first channel
are used) and ``defines`` (the scene XML's ``$NAME`` values, as
``thinlens.load_scene(path, **defines)``: ``"width=64 spp=16"`` in CSV, an
object in JSONL).

Format errors (a missing column, an unparsable init, a duplicate id) raise
ValueError naming the manifest line before anything runs. Whether a target
can be read is the job's own business: an unreadable one fails that job only.
"""
from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

FIELDS = ("id", "scene", "target", "init", "precision", "mask", "defines")
#: Ids name the result files: no path separators, nothing a shell or a file system trips on.
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")


@dataclass(frozen=True)
class Job:
    """One fit: ``scene`` (XML path), ``target`` (image path) and its options (see the module docstring)."""

    id: str
    scene: str
    target: str
    init: tuple[float, float] | None = None
    precision: object = None
    mask: str | None = None
    defines: tuple[tuple[str, str], ...] = field(default_factory=tuple)

    def __post_init__(self):
        if not isinstance(self.id, str) or not _ID.match(self.id):
            raise ValueError(f"job id {self.id!r}: use letters, digits, '.', '_' or '-' (it names the result file)")
        for name in ("scene", "target"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ValueError(f"job {self.id!r}: {name} must be a non-empty path, got {getattr(self, name)!r}")
        if self.init is not None:
            object.__setattr__(self, "init", _init(self.init, f"job {self.id!r}: init"))
        object.__setattr__(self, "defines", tuple(sorted((str(k), str(v)) for k, v in dict(self.defines).items())))

    def to_dict(self) -> dict:
        return {"id": self.id, "scene": self.scene, "target": self.target,
                "init": list(self.init) if self.init else None, "precision": self.precision,
                "mask": self.mask, "defines": dict(self.defines)}


def _init(value, where) -> tuple[float, float]:
    if isinstance(value, str):
        value = [v for v in re.split(r"[,\s;]+", value.strip()) if v]
    try:
        f, a = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: expected two numbers focus_dist,defocus_angle, got {value!r}") from None
    if not (math.isfinite(f) and f > 0 and math.isfinite(a) and 0 < a < 180):
        raise ValueError(f"{where}: need focus_dist > 0 and 0 < defocus_angle < 180, got ({f}, {a})")
    return f, a


def _defines(value, where) -> dict:
    if value in (None, ""):
        return {}
    if isinstance(value, dict):
        return {str(k): str(v) for k, v in value.items()}
    if isinstance(value, str):
        out = {}
        for item in re.split(r"[\s;]+", value.strip()):
            name, sep, v = item.partition("=")
            if not sep or not name:
                raise ValueError(f"{where}: defines: expected NAME=VALUE items, got {item!r}")
            out[name] = v
        return out
    raise ValueError(f"{where}: defines: expected 'NAME=VALUE ...' or an object, got {value!r}")


def _precision(value):
    """CSV cells are text: a number stays a number, anything else is passed on as given."""
    if value in (None, ""):
        return None
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value.strip()
    return value


def job_from_row(row: dict, base: Path | None = None, where: str = "job") -> Job:
    """A :class:`Job` from a manifest row (dict); relative paths are taken from ``base``."""
    unknown = set(row) - set(FIELDS)
    if unknown:
        raise ValueError(f"{where}: unknown column(s) {', '.join(sorted(map(repr, unknown)))}; "
                         f"expected some of {', '.join(FIELDS)}")
    for name in ("scene", "target"):
        if not row.get(name):
            raise ValueError(f"{where}: missing {name!r}")

    def path(p):
        p = str(p).strip()
        return str(base / p) if base is not None and not Path(p).is_absolute() else p

    target = path(row["target"])
    init = row.get("init")
    return Job(id=str(row.get("id") or Path(target).stem).strip(), scene=path(row["scene"]), target=target,
               init=None if init in (None, "") else _init(init, f"{where}: init"),
               precision=_precision(row.get("precision")), mask=path(row["mask"]) if row.get("mask") else None,
               defines=tuple(_defines(row.get("defines"), where).items()))


def read_manifest(path, *, relative_to: str | Path | None = None) -> list[Job]:
    """The jobs of a ``.csv`` (header row) or ``.jsonl`` (one object a line) manifest.

    ``relative_to``: the folder relative paths are taken from (default: the
    manifest's own). Raises ValueError naming the line on a bad row, a
    duplicate id or an unknown extension.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"manifest {str(path)!r}: no such file")
    base = Path(relative_to) if relative_to is not None else path.resolve().parent
    ext = path.suffix.lower()
    rows = []
    with open(path, newline="") as fh:
        if ext == ".csv":
            reader = csv.DictReader(fh, skipinitialspace=True)
            if not reader.fieldnames:
                raise ValueError(f"manifest {str(path)!r}: empty (expected a header row)")
            for row in reader:
                if not any((v or "").strip() for v in row.values()):
                    continue
                if None in row:
                    raise ValueError(f"{path}:{reader.line_num}: more cells than header columns "
                                     f"(quote an init like \"6.5,3\")")
                rows.append((reader.line_num, {k.strip(): (v or "").strip() for k, v in row.items() if k}))
        elif ext in (".jsonl", ".ndjson"):
            for n, line in enumerate(fh, 1):
                if not line.strip():
                    continue
                try:
                    row = json.loads(line)
                except json.JSONDecodeError as e:
                    raise ValueError(f"{path}:{n}: not JSON ({e.msg})") from None
                if not isinstance(row, dict):
                    raise ValueError(f"{path}:{n}: expected an object, got {type(row).__name__}")
                rows.append((n, row))
        else:
            raise ValueError(f"manifest {str(path)!r}: unknown extension {ext!r} (expected .csv or .jsonl)")
    jobs = [job_from_row(row, base, f"{path}:{n}") for n, row in rows]
    if not jobs:
        raise ValueError(f"manifest {str(path)!r}: no jobs")
    check_unique(jobs)
    return jobs


def check_unique(jobs) -> None:
    seen = {}
    for j in jobs:
        if j.id in seen:
            raise ValueError(f"job id {j.id!r} appears twice (targets {seen[j.id]!r} and {j.target!r}); "
                             f"give an id column")
        seen[j.id] = j.target
