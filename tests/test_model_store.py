"""Models on disk: versions, checksums, and a crash at any moment of a save leaves the last
good model loadable."""

from __future__ import annotations

import os

import numpy as np
import pytest

from vsd.model_store import ModelStore, ModelStoreError


def _model(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return dict(
        dofs=["X", "Y"],
        signals=["a", "b", "c"],
        J=rng.normal(size=(3, 2)),
        F=rng.normal(size=(2, 3)),
        s0=rng.normal(size=3),
        r0=np.zeros(2),
        noise=np.full(3, 0.01),
        quality={"cod": [0.99, 0.98], "condition": 2.0},
        trace="traces/t1.csv",
        config_hash="abc",
    )


def test_saved_models_come_back_and_are_versioned(tmp_path):
    store = ModelStore(tmp_path)
    assert store.save(**_model(1)) == 1 and store.save(**_model(2)) == 2
    latest = store.load()
    assert latest.version == 2 and np.array_equal(latest.J, _model(2)["J"])
    assert store.load(1).quality["condition"] == 2.0
    with pytest.raises(ModelStoreError, match="no usable model"):
        ModelStore(tmp_path / "empty").load()


@pytest.mark.parametrize("crash_at", [1, 2, 3, 4])
def test_a_crash_at_any_step_of_a_save_leaves_the_previous_model(tmp_path, monkeypatch, crash_at):
    store = ModelStore(tmp_path)
    store.save(**_model(1))
    calls = {"n": 0}
    real_replace, real_fsync = os.replace, os.fsync

    def crashing(*args):
        calls["n"] += 1
        if calls["n"] == crash_at:
            raise OSError("power cut")
        return real_replace(*args) if len(args) == 2 else real_fsync(*args)

    monkeypatch.setattr(os, "replace", crashing)
    monkeypatch.setattr(os, "fsync", lambda fd: crashing(fd))
    with pytest.raises(OSError):
        store.save(**_model(2))
    monkeypatch.undo()
    model = store.load()
    # either the old model, or the new one if the crash came after it was complete
    assert model.version in (1, 2)
    expected = _model(model.version)
    assert np.array_equal(model.J, expected["J"])


def test_a_damaged_model_file_falls_back_to_the_one_before(tmp_path):
    store = ModelStore(tmp_path)
    store.save(**_model(1))
    store.save(**_model(2))
    path = tmp_path / "model-000002.json"
    path.write_text(path.read_text().replace("0.01", "0.02", 1))  # a flipped digit
    assert store.load().version == 1
    (tmp_path / "current").write_text("garbage")
    assert store.load().version == 1


WRITER = """
import sys
import numpy as np
from vsd.model_store import ModelStore
store = ModelStore(sys.argv[1])
print("writing", flush=True)
k = 0
while True:
    k += 1
    J = np.full((40, 6), float(k))
    store.save(dofs=list("XYZABC"), signals=[f"s{i}" for i in range(40)], J=J, F=J.T,
               s0=np.zeros(40), r0=np.zeros(6), noise=np.ones(40), quality={"k": k},
               trace="t.csv", config_hash="h")
"""


def test_a_writer_killed_at_random_moments_never_leaves_the_store_unusable(tmp_path):
    import random
    import subprocess
    import sys
    import time

    rng = random.Random(7)
    store = ModelStore(tmp_path / "models")
    for _ in range(25):
        writer = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(tmp_path / "models")],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert writer.stdout.readline().strip() == "writing"
        time.sleep(rng.uniform(0.0, 0.05))
        writer.kill()  # SIGKILL: no cleanup of any kind
        writer.wait()
        writer.stdout.close()
        if not store.versions():
            continue
        model = store.load()  # follows the pointer, or falls back to the newest good one
        k = model.quality["k"]
        assert np.all(k == model.J) and model.version >= k  # the content matches its save
        for version in store.versions():  # every file that has a name is whole
            store.load(version)
    assert len(store.versions()) > 5
    store.clean()
    assert not list((tmp_path / "models").glob(".*.tmp"))


MALFORMED = {
    "deeply nested": "[" * 100_000,
    "deep object": '{"a":' * 100_000,
    "not JSON": "\x00\xff garbage",
    "not UTF-8": b"\xff\xfe{}",
    "a list": "[1, 2]",
    "model a list": '{"model": [], "sha256": "x"}',
    "checksum a number": '{"model": {}, "sha256": 1}',
}


@pytest.mark.parametrize("content", MALFORMED.values(), ids=MALFORMED.keys())
def test_a_malformed_model_file_is_the_stores_error_and_the_older_model_is_used(tmp_path, content):
    store = ModelStore(tmp_path)
    store.save(**_model(1))
    store.save(**_model(2))
    path = tmp_path / "model-000002.json"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    with pytest.raises(ModelStoreError, match=r"model-000002\.json"):
        store.load(2)
    assert store.load().version == 1


def _rewrite(path, change) -> None:
    """Change a stored model's body and give it a matching checksum (a file that is whole
    but wrong, not a damaged one)."""
    import json

    from vsd.model_store import _digest

    document = json.loads(path.read_text())
    change(document["model"])
    document["sha256"] = _digest(document["model"])
    path.write_text(json.dumps(document))


WRONG_BODIES = {
    "version a string": lambda b: b.update(version="2"),
    "another version": lambda b: b.update(version=7),
    "dofs not names": lambda b: b.update(dofs=[1, 2]),
    "signals a string": lambda b: b.update(signals="abc"),
    "J ragged": lambda b: b.update(J=[[1.0], [1.0, 2.0]]),
    "J three-dimensional": lambda b: b.update(J=[[[1.0]]]),
    "J nested deeply": lambda b: b.update(J=json_nest(500)),
    "J with a string": lambda b: b.update(J=[["a", 1.0]]),
    "J not finite": lambda b: b.update(J=[[float("nan"), 1.0]]),
    "F infinite": lambda b: b.update(F=[[float("inf")]]),
    "J of another model": lambda b: b.update(J=[[1.0, 2.0, 3.0]] * 2),  # 2×3, not 3×2
    "J a vector": lambda b: b.update(J=[1.0, 2.0, 3.0]),
    "F transposed": lambda b: b.update(F=[[1.0, 2.0]] * 3),
    "s0 too short": lambda b: b.update(s0=[0.0, 0.0]),
    "noise one per DOF": lambda b: b.update(noise=[0.01, 0.01]),
    "r0 one per signal": lambda b: b.update(r0=[0.0, 0.0, 0.0]),
    "quality a list": lambda b: b.update(quality=[]),
    "trace a number": lambda b: b.update(trace=3),
}


def json_nest(depth: int) -> list:
    value: list = [1.0]
    for _ in range(depth):
        value = [value]
    return value


@pytest.mark.parametrize("change", WRONG_BODIES.values(), ids=WRONG_BODIES.keys())
def test_a_model_whose_content_has_the_wrong_shape_is_refused(tmp_path, change):
    store = ModelStore(tmp_path)
    store.save(**_model(1))
    store.save(**_model(2))
    _rewrite(tmp_path / "model-000002.json", change)
    with pytest.raises(ModelStoreError, match=r"model-000002\.json"):
        store.load(2)
    assert store.load().version == 1


def test_only_ascii_digits_name_a_version(tmp_path):
    """``\\d`` matched "١٢٣٤٥٦" (which ``int`` reads as 123456): a stray file named so was a
    version, and the next save numbered itself after it."""
    store = ModelStore(tmp_path)
    store.save(**_model(1))
    (tmp_path / "model-١٢٣٤٥٦.json").write_text("{}")
    assert store.versions() == [1]
    assert store.save(**_model(2)) == 2
