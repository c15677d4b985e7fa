"""Property-based tests (hypothesis) of every reader of user input: the gain
tables (.h, .json, .bin), the scenario and sweep TOML loaders, the fault
specs and the frame decoders. Whatever the input, each either reads it or
refuses it with its own error naming the file or field; nothing else
escapes. The frame decoders of the two controller nodes are also held
against each other: on any frame, the same answer and the same counters."""

import json
import pathlib

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus import frames as F
from firmware_model import gains as G
from firmware_model.backends import create
from firmware_model.cref import CNode
from firmware_model.firmware import FirmwareConfig
from firmware_model.node import ControllerNode
from hil.engine import faults as X
from hil.design import paper
from hil.engine import scenario as S
from hil.campaigns import sweep as W
from hil.engine.receiver import CommandReceiver
from plant_fmu.sensors import CurrentDriver

K = paper.K_AUG
TABLE = G.quantize(K, "q31")
C = F.Contract()
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _read_or_refuse(path: pathlib.Path):
    try:
        t = G.read(path)
    except G.GainTableError as e:
        assert str(path) in str(e)
        return None
    assert t.raw.shape == (2, 10)
    return t


def _mutate(data: bytes, edits) -> bytes:
    b = bytearray(data)
    for pos, value, kind in edits:
        if not b:
            break
        i = pos % len(b)
        if kind == 0:
            b[i] = value
        elif kind == 1:
            del b[i]
        else:
            b.insert(i, value)
    return bytes(b)


EDITS = st.lists(st.tuples(st.integers(0, 10 ** 6), st.integers(0, 255), st.integers(0, 2)), min_size=1, max_size=8)


@SETTINGS
@given(st.sampled_from([".bin", ".json", ".h"]), EDITS)
def test_gain_table_readers_read_or_refuse_any_edit(tmp_path_factory, suffix, edits):
    d = tmp_path_factory.mktemp("g")
    ok = d / f"ok{suffix}"
    G.write(TABLE, ok)
    bad = d / f"bad{suffix}"
    bad.write_bytes(_mutate(ok.read_bytes(), edits))
    _read_or_refuse(bad)


@SETTINGS
@given(st.sampled_from([".bin", ".json", ".h"]), st.binary(max_size=600))
def test_gain_table_readers_refuse_random_bytes(tmp_path_factory, suffix, data):
    p = tmp_path_factory.mktemp("g") / f"x{suffix}"
    p.write_bytes(data)
    assert _read_or_refuse(p) is None


JSON = st.recursive(st.none() | st.booleans() | st.integers(-2 ** 80, 2 ** 80) | st.floats() | st.text(max_size=8),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
                    max_leaves=20)


@SETTINGS
@given(st.sampled_from(["numeric_format", "shift", "period_us", "values", "crc32", "rows"]), JSON)
def test_gain_table_json_fields_of_any_type(tmp_path_factory, field, value):
    d = G.to_json(TABLE)
    d[field] = value
    p = tmp_path_factory.mktemp("g") / "t.json"
    p.write_text(json.dumps(d))
    t = _read_or_refuse(p)
    if t is not None:  # only a field the reader ignores, or the same value again
        assert (t.fmt, t.shift, t.period_us) == (TABLE.fmt, TABLE.shift, TABLE.period_us)
        assert np.array_equal(t.raw, TABLE.raw)


SCENARIO_FIELDS = ["name", "title", "horizon_s", "period_s", "g_mps2", "gains", "controllers", "desired", "initial",
                   "disturbance", "rigid", "paper_table", "faults", "extra"]


@SETTINGS
@given(st.sampled_from(SCENARIO_FIELDS), JSON)
def test_scenario_loader_reads_or_refuses_any_field_value(field, value):
    import tomllib

    base = tomllib.loads((S.SCENARIO_DIR / "vibration.toml").read_text())
    base[field] = value
    try:
        sc = S._from_dict(base, pathlib.Path("x.toml"))
    except S.ScenarioError as e:
        assert "x.toml" in str(e)
        return
    assert sc.horizon_s <= S.MAX_HORIZON_S and all(abs(v) <= S.MAX_STATE for v in sc.x0)


@SETTINGS
@given(EDITS)
def test_sweep_loader_reads_or_refuses_any_edit(tmp_path_factory, edits):
    text = (pathlib.Path(__file__).resolve().parent.parent / "sweeps" / "latency_period.toml").read_bytes()
    p = tmp_path_factory.mktemp("s") / "s.toml"
    p.write_bytes(_mutate(text, edits))
    try:
        W.load(p)
    except W.SweepError as e:
        assert str(p) in str(e)


@SETTINGS
@given(st.text(max_size=60))
def test_fault_specs_parse_or_refuse(text):
    try:
        f = X.parse(text)
    except X.FaultError as e:
        assert "fault" in str(e)
        return
    assert X.parse(f.describe()) == f


_CFG = FirmwareConfig(fmt="q31", hold_ticks=2, rearm_ticks=3)
_PY = ControllerNode(C, create("c", _CFG, TABLE, 1.0, 0.5))
_C = CNode(_CFG, TABLE, 1.0, 0.5)
IDS = st.sampled_from([s.frame_id for s in C.specs.values()] + [0, 0x555, 0x7FF])


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(IDS, st.binary(max_size=8)) | st.tuples(st.integers(0, 200), st.just(b"tick")),
                max_size=40))
def test_frame_decoders_never_crash_and_the_nodes_agree(stream):
    """Random frames (and whole valid ticks, so that the nodes do tick, hold
    and go safe) into the contract's decoder, both nodes and the plant's
    command receiver: no exception but FrameError, equal node answers."""
    _PY.reset()
    _C.reset()
    rx = CommandReceiver(C, CurrentDriver(_CFG.io), 20)
    for fid, data in stream:
        frames = F.tick_frames(C, fid, [fid, 2 * fid, 3 * fid, 4 * fid]) if data == b"tick" else [(fid, data)]
        for f, d in frames:
            try:
                C.decode(f, d)
            except F.FrameError:
                pass
            a, b = _PY.on_frame(f, d), _C.on_frame(f, d)
            assert a == b
            if f == C.frame_id(F.CMD):
                got = rx.take(d)
                assert got is None or len(got[0]) == 2
    assert _PY.to_json() | {"node": "c"} == _C.to_json()
