"""The joint play model stored with the identified model: covered by the content hash,
loaded back with ``JointPlayModel.from_record``; a record that does not check leaves the
model usable without a joint model (the reason said once); ``from_record`` on arbitrary
JSON raises nothing but ``JointPlayError``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from structlog.testing import capture_logs

from vsd.control.joint_play import JointPlayError, JointPlayModel
from vsd.model_store import ModelStore, ModelStoreError, joint_play_of


def _play() -> JointPlayModel:
    scale = 180 / (np.pi * 1000)
    joint_map = scale * np.array([[0.0, 1.0, 0.0], [0.8, 0.0, 0.6], [-0.6, 0.0, 0.8]])
    return JointPlayModel(("X", "Y", "Z"), ("A1", "A2", "A3"), joint_map, np.full(3, 0.0029))


def _model(seed: int, joint_play: dict | None = None) -> dict:
    rng = np.random.default_rng(seed)
    out = dict(
        dofs=["X", "Y", "Z"],
        signals=["a", "b", "c", "d"],
        J=rng.normal(size=(4, 3)),
        F=rng.normal(size=(3, 4)),
        s0=rng.normal(size=4),
        r0=np.zeros(3),
        noise=np.full(4, 0.01),
        quality={"cod": [0.99, 0.98, 0.99], "condition": 2.0},
        trace="traces/t1.csv",
        config_hash="abc",
    )
    if joint_play is not None:
        out["joint_play"] = joint_play
    return out


def _rewrite_record(path, change) -> None:
    """Change the stored joint play and write a matching checksum (a record written by a
    vsd whose checks differ, not a damaged file)."""
    from vsd.model_store import _digest

    document = json.loads(path.read_text())
    change(document["model"]["joint_play"])
    document["sha256"] = _digest(document["model"])
    path.write_text(json.dumps(document))


def test_the_joint_play_comes_back_with_its_model(tmp_path):
    store = ModelStore(tmp_path)
    store.save(**_model(1, _play().record()))
    model = store.load()
    assert model.joint_play == _play().record()
    back = joint_play_of(model)
    assert back is not None and back.joints == ("A1", "A2", "A3")
    assert np.array_equal(back.joint_map, _play().joint_map)
    assert np.array_equal(back.half_width, _play().half_width)


def test_a_model_without_joint_play_has_none(tmp_path):
    store = ModelStore(tmp_path)
    store.save(**_model(1))
    model = store.load()
    assert model.joint_play == {} and joint_play_of(model) is None
    body = json.loads((tmp_path / "model-000001.json").read_text())["model"]
    assert "joint_play" not in body  # older files and their checksums stay as they were


def test_the_joint_play_is_covered_by_the_checksum(tmp_path):
    store = ModelStore(tmp_path)
    store.save(**_model(1))
    store.save(**_model(2, _play().record()))
    path = tmp_path / "model-000002.json"
    path.write_text(path.read_text().replace("0.0029", "0.0039", 1))  # a flipped digit
    assert store.load().version == 1


def test_a_record_that_does_not_check_loads_the_model_without_a_joint_model(tmp_path):
    store = ModelStore(tmp_path)
    store.save(**_model(1, _play().record()))
    _rewrite_record(tmp_path / "model-000001.json", lambda r: r.update(half_width=[-1, 0, 0]))
    with capture_logs() as logs:
        model = store.load()
    assert model.version == 1 and np.isfinite(model.J).all()
    assert joint_play_of(model) is None
    assert model.joint_play == {} and "half widths" in model.joint_play_problem
    said = [e for e in logs if "joint play" in e["event"]]
    assert len(said) == 1


def test_a_joint_play_that_is_not_a_record_refuses_the_file(tmp_path):
    """Not a mapping at all: the file is not one this store wrote (as a provenance that is
    not a dict); the version before is used."""
    store = ModelStore(tmp_path)
    store.save(**_model(1))
    store.save(**_model(2, _play().record()))
    path = tmp_path / "model-000002.json"
    from vsd.model_store import _digest

    document = json.loads(path.read_text())
    document["model"]["joint_play"] = [1, 2]
    document["sha256"] = _digest(document["model"])
    path.write_text(json.dumps(document))
    with pytest.raises(ModelStoreError, match="joint_play"):
        store.load(2)
    assert store.load().version == 1


def test_a_joint_play_for_other_dofs_than_the_model_is_not_used(tmp_path):
    store = ModelStore(tmp_path)
    other = JointPlayModel(("X", "Q"), ("A1", "A2"), np.eye(2), np.zeros(2)).record()
    store.save(**_model(1, other))
    model = store.load()
    assert joint_play_of(model) is None and "Q" in model.joint_play_problem


def test_an_invalid_joint_play_cannot_be_saved(tmp_path):
    store = ModelStore(tmp_path)
    with pytest.raises(JointPlayError):
        store.save(**_model(1, {"dofs": ["X"]}))
    assert store.versions() == []


JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=4),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=4), children, max_size=4)
    ),
    max_leaves=20,
)
FIELDS = ("dofs", "joints", "joint_map", "half_width")


@given(st.one_of(JSON, st.fixed_dictionaries({k: JSON for k in FIELDS})))
def test_from_record_on_arbitrary_json_raises_only_its_own_error(record):
    try:
        model = JointPlayModel.from_record(record)
    except JointPlayError:
        return
    assert np.all(np.isfinite(model.joint_map)) and np.all(model.half_width >= 0)


@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=3),
    st.lists(st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3), min_size=3, max_size=3),
)
def test_from_record_of_a_well_formed_record_checks_its_numbers(half_width, joint_map):
    record = {"dofs": list("XYZ"), "joints": ["A1", "A2", "A3"], "joint_map": joint_map}
    try:
        model = JointPlayModel.from_record({**record, "half_width": half_width})
    except JointPlayError:
        return
    assert model.record()["half_width"] == half_width
