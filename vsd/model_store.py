"""Identified models on disk: versioned, written atomically, and a crash at any moment
leaves the last good model loadable.

Each save writes a new ``model-NNNNNN.json`` (temp file, fsync, rename) and only then moves
the ``current`` pointer to it (the same way). Loading follows the pointer; a pointer or
model file that is missing or damaged falls back to the newest version that reads and
checks (its content hash matches), so a half-written save never replaces a good model.

A model may carry the joint play model of its training (``joint_play``: the record of a
``vsd.control.joint_play.JointPlayModel``, covered by the content hash like the rest). A
record whose hash matches but that does not pass ``JointPlayModel.from_record`` (written by
a vsd with other checks) is not a damaged file: J and F are still the training's, so the
model loads without a joint model and the reason is logged once per load
(``joint_play_problem``) — refusing the file would put an older model in use for a feature
the controller can do without. A ``joint_play`` that is not a mapping at all is a file this
store did not write: refused, as a provenance that is not a dict is.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import structlog

from vsd.control.joint_play import JointPlayError, JointPlayModel
from vsd.trace_csv import atomic_write_text

log = structlog.get_logger("vsd")

POINTER = "current"
_VERSION = re.compile(r"^model-([0-9]{6})\.json$")  # ASCII: int() takes "١" too
ARRAYS = ("J", "F", "s0", "r0", "noise")
# the matrices the controller multiplies with: a NaN there would move the robot blindly
FINITE = ("J", "F")
MAX_FILE = 64 * 1024 * 1024  # a model of 1000 signals × 6 DOFs is well under 1 MiB


class ModelStoreError(RuntimeError):
    """No usable model on disk."""


@dataclass(frozen=True)
class StoredModel:
    version: int
    dofs: list
    signals: list
    J: np.ndarray
    F: np.ndarray
    s0: np.ndarray
    r0: np.ndarray
    noise: np.ndarray
    quality: dict  # COD per DOF, condition, method …
    trace: str  # where the training trace is
    config_hash: str
    # how a version not made by a training came about ({} for a training): reason, job,
    # from_version (a nominal re-teach keeps J and F and records what changed)
    provenance: dict = field(default_factory=dict)
    # the training's joint play model (JointPlayModel.record(); {} when none): read it
    # with ``joint_play_of``; why a stored record is not used ("" when it is, or none)
    joint_play: dict = field(default_factory=dict)
    joint_play_problem: str = ""


def joint_play_of(model: object) -> JointPlayModel | None:
    """The joint play model a stored model carries (None: it has none, or its record did
    not check when it was loaded — ``joint_play_problem`` says why)."""
    record = getattr(model, "joint_play", None)
    if not record:
        return None
    try:
        return JointPlayModel.from_record(record)
    except JointPlayError:  # checked at load: only a model built by hand gets here
        return None


def _digest(body: dict) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


class ModelStore:
    def __init__(self, directory: str | Path):
        self.directory = Path(directory)

    def clean(self) -> int:
        """Remove the temp files of saves that a crash interrupted; how many."""
        if not self.directory.is_dir():
            return 0
        stale = [p for p in self.directory.glob(".*.tmp") if p.is_file()]
        for path in stale:
            path.unlink(missing_ok=True)
        return len(stale)

    def versions(self) -> list[int]:
        if not self.directory.is_dir():
            return []
        found = (_VERSION.match(p.name) for p in self.directory.iterdir())
        return sorted(int(m.group(1)) for m in found if m)

    def save(
        self,
        *,
        dofs,
        signals,
        J,
        F,
        s0,
        r0,
        noise,
        quality: dict,
        trace: str,
        config_hash: str,
        provenance: dict | None = None,
        joint_play: dict | None = None,
    ) -> int:
        """``joint_play``: a ``JointPlayModel.record()`` (checked here: a record that would
        not load back is refused, ``JointPlayError``); None or {}: the model has none."""
        if joint_play:
            JointPlayModel.from_record(joint_play)
        version = (self.versions() or [0])[-1] + 1
        body = {
            "version": version,
            "dofs": list(dofs),
            "signals": list(signals),
            "quality": quality,
            "trace": str(trace),
            "config_hash": config_hash,
            **{
                k: np.asarray(v, float).tolist()
                for k, v in zip(ARRAYS, (J, F, s0, r0, noise), strict=True)
            },
        }
        if provenance:  # absent for a training: older files and their checksums stay valid
            body["provenance"] = provenance
        if joint_play:  # absent without one, as provenance
            body["joint_play"] = dict(joint_play)
        document = {"model": body, "sha256": _digest(body)}
        atomic_write_text(
            self.directory / f"model-{version:06d}.json",
            json.dumps(document, allow_nan=True) + "\n",
        )
        atomic_write_text(self.directory / POINTER, f"{version}\n")
        return version

    def activate(self, version: int) -> StoredModel:
        """Make a stored version the current one (accept, roll back); it must load."""
        model = self._read(version)
        atomic_write_text(self.directory / POINTER, f"{version}\n")
        return model

    def load(self, version: int | None = None) -> StoredModel:
        """The model the pointer names (or ``version``); the newest good one if that fails."""
        if version is not None:
            return self._read(version)
        candidates = sorted(self.versions(), reverse=True)
        pointed = self._pointer()
        if pointed is not None:
            candidates = [pointed] + [v for v in candidates if v != pointed]
        problems = []
        for candidate in candidates:
            try:
                return self._read(candidate)
            except ModelStoreError as exc:
                problems.append(str(exc))
        raise ModelStoreError(
            f"no usable model in {self.directory}"
            + (f": {'; '.join(problems)}" if problems else "")
        )

    def _pointer(self) -> int | None:
        try:
            return int((self.directory / POINTER).read_text().strip())
        except (OSError, ValueError):
            return None

    def _read(self, version: int) -> StoredModel:
        path = self.directory / f"model-{version:06d}.json"
        try:
            if path.stat().st_size > MAX_FILE:
                raise ModelStoreError(f"{path.name}: larger than {MAX_FILE} bytes")
            # RecursionError: a file of nested brackets deeper than the parser goes
            document = json.loads(path.read_bytes())
        except (OSError, ValueError, RecursionError, MemoryError) as exc:
            raise ModelStoreError(f"{path.name}: {type(exc).__name__}: {exc}") from None
        try:
            return _model(document, version)
        except (_MalformedError, RecursionError) as exc:
            raise ModelStoreError(f"{path.name}: {exc}") from None


class _MalformedError(Exception):
    """A model document that parses but is not a model."""


def _shapes(n: int, m: int) -> dict[str, tuple]:
    """Each array's shape for n signals and m DOFs (the controller multiplies them so)."""
    return {"J": (n, m), "F": (m, n), "s0": (n,), "r0": (m,), "noise": (n,)}


def _model(document, version: int) -> StoredModel:
    """The checked content of a parsed model file: every field of the type it must have."""
    if not isinstance(document, dict) or not isinstance(document.get("model"), dict):
        raise _MalformedError('not a model document ({"model": {…}, "sha256": …})')
    body = document["model"]
    if _digest(body) != document.get("sha256"):
        raise _MalformedError("content does not match its checksum")
    if type(body.get("version")) is not int or body["version"] != version:
        raise _MalformedError(f"version is {body.get('version')!r}, the file name says {version}")
    for key in ("dofs", "signals"):
        names = body.get(key)
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise _MalformedError(f"{key} must be a list of names")
    for key, kind in (("quality", dict), ("trace", str), ("config_hash", str)):
        if not isinstance(body.get(key), kind):
            raise _MalformedError(f"{key} must be a {kind.__name__}")
    if not isinstance(body.get("provenance", {}), dict):
        raise _MalformedError("provenance must be a dict")
    if not isinstance(body.get("joint_play", {}), dict):
        raise _MalformedError("joint_play must be a dict")
    arrays = {}
    shapes = _shapes(len(body["signals"]), len(body["dofs"]))
    for key in ARRAYS:
        try:
            array = np.asarray(body.get(key), float)
        except (ValueError, TypeError) as exc:
            raise _MalformedError(f"{key}: not an array of numbers ({exc})") from None
        if array.shape != shapes[key]:
            raise _MalformedError(
                f"{key}: shape {array.shape}, {shapes[key]} for its signals and DOFs"
            )
        if key in FINITE and not np.all(np.isfinite(array)):
            raise _MalformedError(f"{key}: not finite")
        arrays[key] = array
    return StoredModel(
        version,
        body["dofs"],
        body["signals"],
        **arrays,
        quality=body["quality"],
        trace=body["trace"],
        config_hash=body["config_hash"],
        provenance=body.get("provenance", {}),
        **_joint_play(body.get("joint_play", {}), body["dofs"], version),
    )


def _joint_play(record: dict, dofs: list, version: int) -> dict:
    """The stored joint play, checked: a record that does not load (or names DOFs the
    model was not trained in) is dropped, with the reason kept and logged once."""
    if not record:
        return {}
    try:
        model = JointPlayModel.from_record(record)
        unknown = [d for d in model.dofs if d not in dofs]
        if unknown:
            raise JointPlayError(
                f"joint play: DOFs {', '.join(unknown)} are not the model's ({', '.join(dofs)})"
            )
    except (JointPlayError, RecursionError) as exc:
        log.warning("stored joint play not used", version=version, why=str(exc))
        return {"joint_play": {}, "joint_play_problem": str(exc)}
    return {"joint_play": record}


def recorded_ranges(quality: object, dofs: Sequence[str]) -> dict[str, tuple[float, float]]:
    """The linear ranges a model's quality record holds, those well formed (two finite
    numbers, low ≤ high, per trained DOF); a stored record is outside input."""
    ranges = quality.get("linear_range") if isinstance(quality, dict) else None
    if not isinstance(ranges, dict):
        return {}
    out: dict[str, tuple[float, float]] = {}
    for dof in dofs:
        pair = ranges.get(dof)
        if not isinstance(pair, list | tuple) or len(pair) != 2:
            continue
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in pair):
            continue
        try:
            low, high = float(pair[0]), float(pair[1])
        except OverflowError:  # an integer too large for a float (JSON allows it)
            continue
        if np.isfinite(low) and np.isfinite(high) and low <= high:
            out[dof] = (low, high)
    return out
