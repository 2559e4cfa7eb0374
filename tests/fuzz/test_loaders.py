"""Fuzzed inputs for every loader a user can hand a file to (issue 16, item 3).

Each property test starts from a valid file written by the project's own writer, corrupts it in
one structured way drawn by hypothesis (a dropped field, another dtype or shape, NaN/inf, a huge
or negative number, a wrong format string, an object array that would need pickle, an unreadable
member, a wrong-typed JSON value, a truncation at a random offset, flipped or fully random bytes)
and loads it. The property, checked by ``_check``:

- the load succeeds and returns a valid object, which is allowed only when the corruption could
  keep the file valid (``Case.must_fail`` says when it cannot: a dropped required field, an
  object array, a wrong format string, a truncated file, random bytes); or
- it raises ONE exception (not chained) of the loader's own error class, a ``ValueError``
  subclass, whose message contains the file's path and names the field (``names_field``);
  never another type (KeyError, IndexError, TypeError, zipfile.BadZipFile, zlib.error,
  UnicodeDecodeError, MemoryError, RecursionError, OverflowError, pickle errors, ...).

No loader may ever unpickle: ``test_no_loader_unpickles`` hands each one files whose unpickling
would write a marker file, and the marker must never appear.

The default example counts (reproducible: ``derandomize``) keep this file under a minute on two
cores; ``-m slow`` runs longer random searches.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import io
import itertools
import json
import math
import pickle
import re
import shutil
import sqlite3
import string
import tempfile
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scenarios.env import traces as traces_mod
from scenarios.env.traces import TraceError, TraceSet, synthetic_traces
from sg.adaptation.labeling.base import LabelingError
from sg.adaptation.labeling.oracle import GroundTruth
from sg.adaptation.segments.store import SegmentStore, SegmentStoreError
from sg.control.conservative import PARAMS_FORMAT, ConservativeParams, ConservativeParamsError
from sg.core.types import ALL_CLASSES, BEHAVIOR_MAP, Segment
from sg.recognition.checkpoint import CheckpointError, load_checkpoint, load_model, save_checkpoint, weights_sha256
from sg.recognition.model import DualStreamGCN, ModelConfig
from sg.recognition.windows import WindowDataset, WindowDatasetError
from sim.motion.gestures import perform
from sim.motion.participants import make_pool
from sim.motion.recording import FORMAT as REC_FORMAT
from sim.motion.recording import REQUIRED_KEYS as REC_KEYS
from sim.motion.recording import Recording, RecordingError, load_recording, save_recording, validate_recording

_COMMON = dict(deadline=None, database=None, print_blob=True,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much])


def fast(n: int) -> settings:
    """Bounded, reproducible runs for the default suite."""
    return settings(max_examples=n, derandomize=True, **_COMMON)


def slow(n: int) -> settings:
    """Longer random runs behind ``-m slow``."""
    return settings(max_examples=n, **_COMMON)


_SERIAL = itertools.count()


@dataclass(frozen=True)
class Case:
    """One corrupted file: what was done to which field, and whether a valid file can remain."""

    kind: str
    field: str | None        # the member or key corrupted; None for whole-file garbage
    payload: bytes = dataclasses.field(repr=False)  # the bytes handed to the loader
    must_fail: bool = False  # no valid file can come out of this corruption
    strict: bool = False     # the error must name ``field`` itself, not just a field that must agree with it


@dataclass
class Spec:
    """How one loader is fuzzed and judged."""

    name: str
    load: Callable[[Path], object]
    error: type[ValueError]
    fields: frozenset[str]                         # every field of the format
    related: Callable[[str], set[str]]             # fields an error about a corrupted field may name instead
    file_level: re.Pattern                         # how the loader says "this is not a valid X at all"
    check_valid: Callable[[object], None]
    suffix: str = ".npz"
    # npz loaders only
    raw: dict[str, bytes] = dataclasses.field(default_factory=dict, repr=False)
    arrays: dict[str, np.ndarray] = dataclasses.field(default_factory=dict, repr=False)
    payload: bytes = dataclasses.field(default=b"", repr=False)
    required: frozenset[str] = frozenset()
    finite: frozenset[str] = frozenset()
    format_field: str = "format"
    format_value: str = ""
    json_fields: dict[str, Callable] = dataclasses.field(default_factory=dict)
    # where the payload goes: (folder, payload) -> (what to load, path the error must name); default a file
    place: Callable[[Path, bytes], tuple[Path, Path]] | None = None


# --- what "names the field" means ----------------------------------------------------------------


def _mentions(message: str, name: str) -> bool:
    """``name`` appears in ``message`` as a whole identifier (``'phases'``, ``phases[0]``, ``meta.window``)."""
    return re.search(rf"(?<![A-Za-z0-9_]){re.escape(name)}(?![A-Za-z0-9_])", message) is not None


def names_field(spec: Spec, case: Case, message: str) -> bool:
    """Whether an error message (with the file's path removed) names the field, per loader.

    - Whole-file garbage (``case.field is None``: truncation, flipped or random bytes, a .npy or a
      pickle instead of the file): the message says the file is not a valid file of its kind
      (``spec.file_level``), or names a field of the format (a flipped byte may break one member).
    - A strict corruption of field F (F dropped, an object array, an unreadable member, an impossible
      header, unparsable JSON, a wrong format string): the message names F.
    - Any other corruption of F (dtype, shape, value): the message names F or one of the fields that
      must agree with F (``spec.related``): a shorter ``body`` may be reported as the ``hands`` that
      no longer match it, a changed ``fps`` as the ``phases`` that now outlast the recording.
    """
    if case.field is None:
        return bool(spec.file_level.search(message)) or any(_mentions(message, f) for f in spec.fields)
    names = {case.field} if case.strict else {case.field} | spec.related(case.field)
    return any(_mentions(message, n) for n in names)


def _assert_clean_error(spec: Spec, case: Case, path: Path, exc: BaseException) -> None:
    where = f"{spec.name}: {case.kind} of {case.field!r} raised {type(exc).__name__}: {exc}"
    assert isinstance(exc, spec.error) and isinstance(exc, ValueError), f"wrong exception type ({where})"
    assert exc.__cause__ is None and (exc.__context__ is None or exc.__suppress_context__), f"chained exception ({where})"
    message = str(exc)
    assert str(path) in message, f"message does not name the file ({where})"
    assert names_field(spec, case, message.replace(str(path), "")), f"message does not name the field ({where})"


def _check(spec: Spec, case: Case, folder: Path) -> None:
    """The property: a valid object, or one clean error naming file and field."""
    if spec.place is None:
        target = named = folder / f"{spec.name}-{next(_SERIAL)}{spec.suffix}"
        target.write_bytes(case.payload)
    else:
        target, named = spec.place(folder, case.payload)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # overflow on casts of huge values is expected
            obj = spec.load(target)
    except Exception as exc:  # the property is about which exception escapes
        _assert_clean_error(spec, case, named, exc)
    else:
        assert not case.must_fail, f"{spec.name}: {case.kind} of {case.field!r} loaded without an error"
        spec.check_valid(obj)
    finally:
        if target.is_dir():
            shutil.rmtree(target)
        else:
            target.unlink(missing_ok=True)


# --- generic corruptions ------------------------------------------------------------------------------

HUGE_NUMBERS = (0, -1, -7, 2**31, -(2**31) - 1, 2**53 + 1, 2**63 - 1, -(2**63), 2**64 - 1, 10**30, 1e308, -1e308,
                5e-324, 3.5e38, -3.5e38, 1e39)
DTYPES = ("float16", "float32", "float64", "int8", "int32", "int64", "uint8", "uint64", "bool", "complex64",
          "<U7", "|S7", "|V4", "M8[s]", [("a", "<f4"), ("b", "<i4")])
SHAPES = ("scalar", "empty", "fewer", "more", "extra_axis", "drop_axis", "flat", "transpose")
HUGE_HEADERS = ((10**12,), (2**40, 133, 3), (2**62, 4), (2**31, 2**31, 2**31))
JSON_JUNK = (None, True, False, 0, -1, 2**31, 2**63, -(2**63) - 1, 10**400, 1e308, -1e308, float("nan"),
             float("inf"), float("-inf"), "", "x", "stop", [], {}, [1, 2], {"a": 1}, [[]], [None], [0.5, 0.5, 0.5])
DEEP_JSON = "[" * 50_000 + "]" * 50_000
LONG_INT = "9" * 5000  # Python's json refuses integers of over 4300 digits
INVALID_JSON = ("", "{", "[1,", "{'a': 1}", '{"a": }', "nan?", "\x00", "{} {}", '"unterminated', '{"a": ' + LONG_INT + "}")


def _json_values() -> st.SearchStrategy:
    scalars = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=6)
    return st.one_of(
        st.sampled_from(JSON_JUNK), scalars,
        st.recursive(scalars, lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=5), c, max_size=3),
                     max_leaves=6),
    )


def _finite_number(v) -> bool:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _npy(arr: np.ndarray, allow_pickle: bool = False) -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, np.asanyarray(arr), allow_pickle=allow_pickle)
    return buffer.getvalue()


def _zip(members: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in members.items():
            archive.writestr(f"{name}.npy", data)
    return buffer.getvalue()


def _unzip(payload: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(payload)) as archive:
        return {n[: -len(".npy")]: archive.read(n) for n in archive.namelist()}


def _recast(arr: np.ndarray, dtype) -> np.ndarray:
    dtype = np.dtype(dtype)
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            return arr.astype(dtype)
    except (TypeError, ValueError, OverflowError):
        return np.zeros(arr.shape, dtype)


def _reshape(arr: np.ndarray, how: str) -> np.ndarray:
    try:
        if how == "scalar":
            return arr.reshape(-1)[:1].reshape(()) if arr.size else np.zeros((), arr.dtype)
        if how == "empty":
            return arr[:0] if arr.ndim else np.zeros((0,), arr.dtype)
        if how == "fewer":
            return arr[: max(0, arr.shape[0] - 1)] if arr.ndim else arr[None]
        if how == "more":
            return np.concatenate([arr, arr[:1]]) if arr.ndim and arr.shape[0] else arr[None]
        if how == "extra_axis":
            return arr[None]
        if how == "drop_axis":
            return arr[..., 0] if arr.ndim and arr.shape[-1] else arr[None]
        if how == "flat":
            return arr.reshape(-1)
        return arr.T
    except (IndexError, ValueError):
        return arr[None]


def _number_array(value, shape: tuple) -> np.ndarray:
    if isinstance(value, int) and -(2**63) <= value < 2**63:
        dtype = np.int64
    elif isinstance(value, int) and 0 <= value < 2**64:
        dtype = np.uint64
    else:
        dtype = np.float64
    return np.full(shape, value, dtype)


def _huge_header(dtype: np.dtype, shape: tuple) -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": np.lib.format.dtype_to_descr(dtype),
                                                  "fortran_order": False, "shape": shape})
    return buffer.getvalue() + bytes(64)


NPZ_MEMBER_KINDS = ("drop", "dtype", "shape", "nonfinite", "number", "string", "object", "member_bytes",
                    "huge_header", "json", "extra")
FILE_KINDS = ("truncate", "flip", "random", "npy", "pickle")


@st.composite
def file_cases(draw, payload: bytes, kinds: tuple[str, ...] = FILE_KINDS) -> Case:
    """Whole-file garbage: a truncation, flipped bytes, random bytes, a .npy or a pickle instead."""
    kind = draw(st.sampled_from(kinds))
    if kind == "truncate":
        return Case(kind, None, payload[: draw(st.integers(0, len(payload) - 1))], must_fail=True)
    if kind == "flip":
        data = bytearray(payload)
        for _ in range(draw(st.integers(1, 8))):
            data[draw(st.integers(0, len(data) - 1))] ^= draw(st.integers(1, 255))
        return Case(kind, None, bytes(data))
    if kind == "random":
        return Case(kind, None, draw(st.binary(min_size=1, max_size=2048)), must_fail=True)
    if kind == "npy":
        return Case(kind, None, _npy(np.zeros((4, 3), np.float32)), must_fail=True)
    return Case(kind, None, pickle.dumps({"format": "x", "data": [1, 2, 3]}), must_fail=True)


@st.composite
def npz_cases(draw, spec: Spec) -> Case:
    """One structured corruption of one member of a valid .npz, or whole-file garbage."""
    kind = draw(st.sampled_from(NPZ_MEMBER_KINDS + ("file",) * 3))
    if kind == "file":
        return draw(file_cases(spec.payload))
    names = sorted(spec.raw)
    if kind == "nonfinite":
        names = [n for n in names if spec.arrays[n].dtype.kind == "f" and spec.arrays[n].size]
    elif kind == "json":
        names = sorted(spec.json_fields)
    name = draw(st.sampled_from(names))
    arr = spec.arrays[name]
    members = dict(spec.raw)
    must_fail = strict = False
    if kind == "drop":
        del members[name]
        must_fail = strict = name in spec.required
    elif kind == "dtype":
        members[name] = _npy(_recast(arr, draw(st.sampled_from(DTYPES))))
    elif kind == "shape":
        members[name] = _npy(_reshape(arr, draw(st.sampled_from(SHAPES))))
    elif kind == "nonfinite":
        bad = arr.copy()
        bad.flat[draw(st.integers(0, arr.size - 1))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        members[name] = _npy(bad)
        must_fail = strict = name in spec.finite
    elif kind == "number":
        shape = draw(st.sampled_from([(), arr.shape]))
        members[name] = _npy(_number_array(draw(st.sampled_from(HUGE_NUMBERS)), shape))
    elif kind == "string":
        text = draw(st.text(max_size=16))
        as_bytes = draw(st.booleans())
        members[name] = _npy(np.array(text.encode("utf-8") if as_bytes else text))
        if name == spec.format_field:
            must_fail = strict = as_bytes or text != spec.format_value
    elif kind == "object":
        value = draw(st.sampled_from([{"a": 1}, [1, 2], "x", None, 1.5]))
        obj = np.empty((2,), dtype=object)
        obj[0], obj[1] = value, "y"
        members[name] = _npy(obj, allow_pickle=True)
        must_fail = strict = True
    elif kind == "member_bytes":
        raw = spec.raw[name]
        members[name] = (raw[: draw(st.integers(0, len(raw) - 1))] if draw(st.booleans())
                         else draw(st.binary(max_size=256)))
        must_fail = strict = True
    elif kind == "huge_header":
        members[name] = _huge_header(arr.dtype, draw(st.sampled_from(HUGE_HEADERS)))
        must_fail = strict = True
    elif kind == "json":
        text, must_fail = draw(spec.json_fields[name]())
        members[name] = _npy(np.array(text))
        strict = True
    else:  # extra
        members["zz_extra"] = _npy(np.arange(3))
    return Case(kind, name, _zip(members), must_fail, strict)


def _npz_spec(name: str, path: Path, **kw) -> Spec:
    payload = path.read_bytes()
    raw = _unzip(payload)
    arrays = {k: np.lib.format.read_array(io.BytesIO(v), allow_pickle=False) for k, v in raw.items()}
    return Spec(name=name, raw=raw, arrays=arrays, payload=payload, fields=frozenset(raw), **kw)


def _json_meta(base: dict, mutate: Callable) -> Callable[[], st.SearchStrategy]:
    """A strategy of (text, must_fail) for a JSON-object member: unparsable, too deep, not an object
    (must_fail None: the loader decides whether that is allowed), or ``base`` with one key changed by
    ``mutate`` (which returns (meta, must_fail))."""

    @st.composite
    def strategy(draw):
        choice = draw(st.sampled_from(["invalid", "deep", "not_object", "mutate", "mutate"]))
        if choice == "invalid":
            return draw(st.sampled_from(INVALID_JSON)), True
        if choice == "deep":
            return DEEP_JSON, True
        if choice == "not_object":
            return json.dumps(draw(_json_values().filter(lambda v: not isinstance(v, dict)))), None
        meta, must_fail = mutate(draw, json.loads(json.dumps(base)))
        return json.dumps(meta), must_fail

    return strategy


# --- recordings (sg-recording/1) ---------------------------------------------------------------------


def _valid_colour(value) -> bool:
    return (isinstance(value, list) and len(value) == 3
            and all(isinstance(c, (int, float)) and not isinstance(c, bool) and 0.0 <= c <= 1.0 for c in value))


def _recording_meta_mutation(draw, meta: dict):
    target = draw(st.sampled_from(["appearance", "colour", "other"]))
    value = draw(_json_values())
    if target == "appearance":
        meta["appearance"] = value
        return meta, True  # junk never holds the four colours
    if target == "colour":
        meta["appearance"][draw(st.sampled_from(["skin", "shirt", "trousers", "hair"]))] = value
        return meta, not _valid_colour(value)
    meta[draw(st.sampled_from(["seed", "generator", "take", "new_key"]))] = value  # free-form keys
    return meta, False


def _check_recording(rec) -> None:
    assert isinstance(rec, Recording)
    validate_recording(rec, source="<reloaded>")


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="module")
def recording_spec(folder) -> Spec:
    full = perform(make_pool("lab")[0], "wave", 0)
    rec = Recording(joints=full.joints[:40], fps=full.fps, label=full.label, participant=full.participant,
                    phases=np.array([[0.2, 1.0]], np.float32), meta=full.meta)
    path = save_recording(folder / "base-recording.npz", rec)

    @st.composite
    def meta_cases(draw):
        text, must_fail = draw(_json_meta(rec.meta, _recording_meta_mutation)())
        return text, True if must_fail is None else must_fail  # meta must be a JSON object

    group = {"joints", "fps", "phases"}
    return _npz_spec(
        "recording", path, load=load_recording, error=RecordingError,
        related=lambda f: group if f in group else {f},
        file_level=re.compile(r"not a readable \.npz file|no such file"),
        check_valid=_check_recording, required=frozenset(REC_KEYS), finite=frozenset({"joints", "phases", "fps"}),
        format_value=REC_FORMAT, json_fields={"meta": meta_cases},
    )


@fast(160)
@given(data=st.data())
def test_recording_loader_fuzzed(data, recording_spec, folder):
    _check(recording_spec, data.draw(npz_cases(recording_spec)), folder)


@pytest.mark.stress
@slow(2000)
@given(data=st.data())
def test_recording_loader_fuzzed_long(data, recording_spec, folder):
    _check(recording_spec, data.draw(npz_cases(recording_spec)), folder)


# --- window sets (sg-windows/1) --------------------------------------------------------------------------

WINDOW_REQUIRED = frozenset({"format", "body", "hands", "face", "label", "subject", "clip", "classes", "image_size"})


def _check_windows(ds) -> None:
    assert isinstance(ds, WindowDataset)
    ds.validate("<reloaded>")
    assert all(isinstance(c, str) for c in ds.classes) and all(v > 0 for v in ds.image_size)
    assert isinstance(ds.meta, dict)


@pytest.fixture(scope="module")
def windows_spec(folder) -> Spec:
    rng = np.random.default_rng(0)
    n, t = 6, 16
    body = np.concatenate([rng.uniform(0, 640, (n, t, 11, 2)), rng.uniform(0, 1, (n, t, 11, 1))], -1)
    hands = np.concatenate([rng.uniform(0, 640, (n, t, 42, 2)), rng.uniform(0, 1, (n, t, 42, 1))], -1)
    face = np.concatenate([rng.uniform(-1, 1, (n, t, 2)), rng.uniform(0, 1, (n, t, 1))], -1)
    ds = WindowDataset(body, hands, face, np.arange(n) % 3, [f"s{i % 2}" for i in range(n)],
                       [f"clip{i // 2}" for i in range(n)], ("come", "wave", "stop"), (640, 480), {"source": "test"})
    path = folder / "base-windows.npz"
    ds.save(path)

    def mutate(draw, meta):
        meta[draw(st.sampled_from(["source", "new"]))] = draw(_json_values())
        return meta, False

    @st.composite
    def meta_cases(draw):
        text, must_fail = draw(_json_meta(ds.meta, mutate)())
        return text, bool(must_fail)  # a meta that is not an object is kept as {"meta": value}

    per_window = {"body", "hands", "face", "label", "subject", "clip"}
    related = {**{f: per_window for f in per_window}, "label": per_window | {"classes"}, "classes": {"classes", "label"}}
    return _npz_spec(
        "windows", path, load=WindowDataset.load, error=WindowDatasetError,
        related=lambda f: set(related.get(f, {f})),
        file_level=re.compile(r"not a readable \.npz file|file not found"),
        check_valid=_check_windows, required=WINDOW_REQUIRED, finite=frozenset({"body", "hands", "face"}),
        format_value="sg-windows/1", json_fields={"meta": meta_cases},
    )


@fast(160)
@given(data=st.data())
def test_window_set_loader_fuzzed(data, windows_spec, folder):
    _check(windows_spec, data.draw(npz_cases(windows_spec)), folder)


@pytest.mark.stress
@slow(2000)
@given(data=st.data())
def test_window_set_loader_fuzzed_long(data, windows_spec, folder):
    _check(windows_spec, data.draw(npz_cases(windows_spec)), folder)


# --- perception traces (sg-traces/2) ---------------------------------------------------------------------


def _check_traces(tr) -> None:
    assert isinstance(tr, TraceSet)
    traces_mod.validate(tr, source="<reloaded>")
    assert isinstance(tr.pool, str) and all(isinstance(c, str) for c in tr.classes)
    assert math.isfinite(tr.fps) and len(tr.image_size) == 2 and all(int(v) > 0 for v in tr.image_size)
    assert isinstance(tr.meta, dict)


def _positive_number(value) -> bool:
    return _finite_number(value) and value > 0


@pytest.fixture(scope="module")
def traces_spec(folder) -> Spec:
    traces = synthetic_traces(ALL_CLASSES, gestures=("wave", "stop"), participants=1)
    path = traces.save(folder / "base-traces.npz")

    def mutate(draw, meta):
        key = draw(st.sampled_from(list(traces_mod.META_FIELDS) + ["generator", "seed"]))
        if draw(st.booleans()) and key in meta:
            del meta[key]
            return meta, key in traces_mod.META_FIELDS
        value = draw(_json_values())
        meta[key] = value
        return meta, key in traces_mod.META_FIELDS and not _positive_number(value)

    @st.composite
    def meta_cases(draw):
        text, must_fail = draw(_json_meta(traces.meta, mutate)())
        return text, True if must_fail is None else must_fail

    arrays = {f"frame_{k}" for k in traces_mod.FRAME_FIELDS} | {f"trial_{k}" for k in traces_mod.TRIAL_FIELDS}
    bookkeeping = arrays | {"classes"}
    return _npz_spec(
        "traces", path, load=TraceSet.load, error=TraceError,
        related=lambda f: bookkeeping if f in bookkeeping else {f},
        file_level=re.compile(r"not a readable \.npz trace file|no such trace file"),
        check_valid=_check_traces,
        required=frozenset({"format", "classes", "fps", "pool", "image_size", "meta"} | arrays),
        finite=frozenset({"fps", "frame_fused", "frame_body", "frame_hand", "frame_u", "frame_u_terms", "frame_t",
                          "frame_true_distance", "trial_facing", "trial_distance0", "trial_stroke", "trial_onset",
                          "trial_end", "trial_duration"}),
        format_value=traces_mod.FORMAT, json_fields={"meta": meta_cases},
    )


@fast(160)
@given(data=st.data())
def test_trace_loader_fuzzed(data, traces_spec, folder):
    _check(traces_spec, data.draw(npz_cases(traces_spec)), folder)


@pytest.mark.stress
@slow(2000)
@given(data=st.data())
def test_trace_loader_fuzzed_long(data, traces_spec, folder):
    _check(traces_spec, data.draw(npz_cases(traces_spec)), folder)


# --- checkpoints (safetensors + JSON metadata) -----------------------------------------------------------

CKPT_REQUIRED = ("classes", "layout", "model_config", "weights_sha256", "format")


@dataclass
class CheckpointBase:
    state: dict[str, torch.Tensor]
    meta: dict
    payload: bytes


def _safetensors(state: dict[str, torch.Tensor], metadata: dict[str, str] | None) -> bytes:
    from safetensors.torch import save

    return save({k: v.contiguous() for k, v in state.items()}, metadata=metadata)


def _check_model(result) -> None:
    model, meta = result
    assert isinstance(model, DualStreamGCN) and isinstance(meta, dict)
    classes = meta["classes"]
    assert isinstance(classes, list) and len(set(classes)) == len(classes) >= 2
    assert all(bool(torch.isfinite(p).all()) for p in model.state_dict().values() if p.is_floating_point())


@pytest.fixture(scope="module")
def checkpoint_base(folder) -> CheckpointBase:
    torch.manual_seed(0)
    config = ModelConfig.small()
    path = folder / "base.safetensors"
    save_checkpoint(path, DualStreamGCN(config, len(ALL_CLASSES)),
                    {"classes": list(ALL_CLASSES), "layout": config.layout, "model_config": config.to_dict(),
                     "temperature": 1.5})
    state, meta = load_checkpoint(path)
    return CheckpointBase(state, meta, path.read_bytes())


def _checkpoint_spec(base: CheckpointBase) -> Spec:
    keys = set(base.meta) | {"sg_metadata"}
    return Spec(
        name="checkpoint", suffix=".safetensors", load=load_model, error=CheckpointError,
        fields=frozenset(keys | set(base.state)),
        related=lambda f: ({f, "model_config"} if f.startswith("model_config")
                           else {f, "format"} if f == "sg_metadata" else {f}),
        file_level=re.compile(r"not a readable safetensors checkpoint|weights cannot be read|file not found"),
        check_valid=_check_model,
    )


@st.composite
def checkpoint_cases(draw, base: CheckpointBase) -> Case:
    """A corrupted metadata value, raw header, tensor (with the hash recomputed or not), or file."""
    kind = draw(st.sampled_from(["m_drop", "m_junk", "m_config", "m_config_huge", "m_config_drop", "m_classes",
                                 "m_raw", "m_nometa", "m_extra", "t_dtype", "t_shape", "t_nonfinite",
                                 "t_huge", "t_drop", "t_extra", "header", "file", "file"]))
    meta = json.loads(json.dumps(base.meta))
    state = dict(base.state)
    if kind == "file":
        return draw(file_cases(base.payload))
    if kind == "header":
        junk = draw(st.sampled_from([b"\xff\xfe", b"{}", b'{"w": {"dtype": "F32", "shape": [9], "data_offsets": [0, 999]}}',
                                     b'{"w": {"dtype": "XX", "shape": [1], "data_offsets": [0, 4]}}', b"[]", b"null"]))
        size = draw(st.sampled_from([len(junk), 2**63, 2**40, 0, len(junk) + 5]))
        return Case(kind, None, size.to_bytes(8, "little") + junk + bytes(8), must_fail=True)
    if kind.startswith("t_"):
        name = draw(st.sampled_from(sorted(state)))
        t = state[name]
        if kind == "t_dtype":
            state[name] = t.to(draw(st.sampled_from([torch.float64, torch.float16, torch.bfloat16, torch.int64,
                                                     torch.int8, torch.bool, torch.uint8])))
        elif kind == "t_shape":
            how = draw(st.sampled_from(["fewer", "extra_axis", "flat", "scalar", "empty"]))
            state[name] = {"fewer": lambda: t[:-1] if t.dim() and t.shape[0] else t.unsqueeze(0),
                           "extra_axis": lambda: t.unsqueeze(0), "flat": lambda: t.reshape(-1),
                           "scalar": lambda: t.reshape(-1)[:1].reshape(()) if t.numel() else torch.zeros(()),
                           "empty": lambda: t.reshape(-1)[:0]}[how]().clone()
        elif kind in ("t_nonfinite", "t_huge"):
            bad = t.to(torch.float32).clone() if not t.is_floating_point() else t.clone()
            if bad.numel():
                value = draw(st.sampled_from([math.nan, math.inf, -math.inf])) if kind == "t_nonfinite" else 3.0e38
                bad.reshape(-1)[draw(st.integers(0, bad.numel() - 1))] = value
            state[name] = bad
        elif kind == "t_drop":
            del state[name]
        else:
            name = "zz_extra"
            state[name] = torch.zeros(3)
        rehash = draw(st.booleans())
        digest = weights_sha256(state)
        changed = digest != base.meta["weights_sha256"]
        if rehash:
            meta["weights_sha256"] = digest
        # torch fills a missing BatchNorm num_batches_tracked itself, and reads a 0-d weight from a
        # 1-element one (old checkpoints), so these changes keep the file loadable
        optional = (kind == "t_drop" and name.endswith("num_batches_tracked")) or (
            name in state and name in base.state and base.state[name].dim() == 0 and tuple(state[name].shape) == (1,))
        shape_changed = not optional and (name not in base.state or name not in state
                                          or state[name].shape != base.state[name].shape)
        must_fail = (changed and not rehash) or (changed and (shape_changed or kind == "t_nonfinite"))
        names_ok = name if rehash else "weights_sha256"
        return Case(kind, names_ok, _safetensors(state, {"sg_metadata": json.dumps(meta)}), must_fail)
    if kind == "m_raw":
        text = draw(st.sampled_from(INVALID_JSON + (DEEP_JSON, "[]", "1", '"x"', "null")))
        return Case(kind, "sg_metadata", _safetensors(state, {"sg_metadata": text}), must_fail=True)
    if kind == "m_nometa":
        metadata = draw(st.sampled_from([None, {"other": "x"}, {"format": "pt"}]))
        return Case(kind, "sg_metadata", _safetensors(state, metadata), must_fail=True, strict=True)
    field, must_fail = None, False
    if kind == "m_drop":
        field = draw(st.sampled_from(sorted(meta)))
        del meta[field]
        must_fail = field in CKPT_REQUIRED
    elif kind == "m_junk":
        field = draw(st.sampled_from(sorted(meta)))
        value = draw(_json_values())
        meta[field] = value
        must_fail = field in CKPT_REQUIRED and value != base.meta[field]
    elif kind in ("m_config", "m_config_huge", "m_config_drop"):
        sub = draw(st.sampled_from(sorted(meta["model_config"])))
        field = f"model_config.{sub}"
        if kind == "m_config_drop":
            del meta["model_config"][sub]
        elif kind == "m_config_huge":
            meta["model_config"][sub] = draw(st.sampled_from([10**9, 2**31, 2**63, 10**400, -(10**9), 1e308,
                                                              float("nan"), float("inf"), 50_000, 5_000, [10**9], [-1]]))
        else:
            meta["model_config"][sub] = draw(_json_values())
    elif kind == "m_classes":
        field = "classes"
        classes = list(ALL_CLASSES)
        choice = draw(st.sampled_from(["one", "more", "non_str", "duplicate", "empty"]))
        meta["classes"] = {"one": classes[:1], "more": classes + ["extra"], "non_str": classes[:-1] + [7],
                           "duplicate": classes[:-1] + classes[:1], "empty": []}[choice]
        must_fail = True
    else:  # m_extra
        field = "extra_key"
        meta[field] = draw(_json_values())
    return Case(kind, field, _safetensors(state, {"sg_metadata": json.dumps(meta)}), must_fail)


def _checkpoint_case_spec(base: CheckpointBase, case: Case) -> Spec:
    spec = _checkpoint_spec(base)
    if case.kind.startswith("t_") and case.field != "weights_sha256":
        spec.related = lambda f: {f, "model_config"}  # the tensor or the config it does not fit
    return spec


@fast(80)
@given(data=st.data())
def test_checkpoint_loader_fuzzed(data, checkpoint_base, folder):
    case = data.draw(checkpoint_cases(checkpoint_base))
    _check(_checkpoint_case_spec(checkpoint_base, case), case, folder)


@pytest.mark.stress
@slow(1500)
@given(data=st.data())
def test_checkpoint_loader_fuzzed_long(data, checkpoint_base, folder):
    case = data.draw(checkpoint_cases(checkpoint_base))
    _check(_checkpoint_case_spec(checkpoint_base, case), case, folder)


# --- JSON files: policy parameters and oracle ground truth -----------------------------------------------


@st.composite
def text_cases(draw, text: str) -> Case:
    """Text-level damage to a JSON file: truncation, flipped bytes, invalid UTF-8, a BOM, deep nesting, garbage."""
    data = text.encode("utf-8")
    kind = draw(st.sampled_from(["truncate", "flip", "invalid_utf8", "bom", "deep", "long_int", "random", "empty",
                                 "pickle"]))
    if kind == "truncate":
        k = draw(st.integers(0, len(data) - 1))
        return Case(kind, None, data[:k], must_fail=k < len(data.rstrip()))
    if kind == "flip":
        buf = bytearray(data)
        for _ in range(draw(st.integers(1, 4))):
            buf[draw(st.integers(0, len(buf) - 1))] ^= draw(st.integers(1, 255))
        return Case(kind, None, bytes(buf))
    if kind == "invalid_utf8":
        k = draw(st.integers(0, len(data)))
        return Case(kind, None, data[:k] + draw(st.sampled_from([b"\xff", b"\xc3", b"\xed\xa0\x80", b"\x80\x80"])) + data[k:],
                    must_fail=True)
    if kind == "bom":
        return Case(kind, None, b"\xef\xbb\xbf" + data)
    if kind == "deep":
        return Case(kind, None, DEEP_JSON.encode(), must_fail=True)
    if kind == "long_int":  # the first number of the file becomes a 5000-digit integer
        changed = re.sub(r"(?<=[:\[,\s])-?\d+(?:\.\d+)?(?:[eE][+-]?\d+)?(?=[,\]}\s])", LONG_INT, text, count=1)
        return Case(kind, None, changed.encode(), must_fail=changed != text)
    if kind == "random":
        return Case(kind, None, draw(st.binary(max_size=512)))
    if kind == "empty":
        return Case(kind, None, b"", must_fail=True)
    return Case(kind, None, pickle.dumps({"format": "x"}), must_fail=True)


JSON_FILE_LEVEL = re.compile(r"not valid JSON|not a readable|cannot read|expected a JSON object|must be a JSON object|not UTF-8")
PARAM_FIELDS = tuple(f.name for f in dataclasses.fields(ConservativeParams))
NUMERIC_PARAMS = ("threshold", "cooldown_s", "approach_stop_distance_m", "smoothing_windows", "engage_dwell_s",
                  "stop_memory_s", "visible_within_s", "proximity_halt_m")
HUGE_JSON = (10**400, -(10**400), 1e308, -1e308, float("nan"), float("inf"), float("-inf"), 2**63, -1, -0.0, 5e-324)


def _params_spec() -> Spec:
    distance = {"approach_stop_distance_m", "proximity_halt_m"}
    return Spec(
        name="params", suffix=".json", load=ConservativeParams.load, error=ConservativeParamsError,
        fields=frozenset(PARAM_FIELDS + ("format",)),
        related=lambda f: distance if f in distance else {f},
        file_level=JSON_FILE_LEVEL, check_valid=lambda p: isinstance(p, ConservativeParams) or pytest.fail("not params"),
    )


def _dump(data) -> bytes:
    return (json.dumps(data, indent=2) + "\n").encode("utf-8")


@st.composite
def params_cases(draw, base: dict, text: str) -> Case:
    kind = draw(st.sampled_from(["junk", "number", "drop", "unknown", "format", "top", "threshold_entry",
                                 "gated_entry", "text", "text"]))
    if kind == "text":
        return draw(text_cases(text))
    data = json.loads(text)
    if kind == "top":
        return Case(kind, None, _dump(draw(_json_values().filter(lambda v: not isinstance(v, dict)))), must_fail=True)
    if kind == "unknown":
        key = draw(st.text(string.ascii_letters + "_", min_size=1, max_size=10).filter(lambda k: k not in base))
        data[key] = draw(_json_values())
        return Case(kind, key, _dump(data), must_fail=True, strict=True)
    if kind == "format":
        value = draw(_json_values())
        data["format"] = value
        return Case(kind, "format", _dump(data), must_fail=value != PARAMS_FORMAT, strict=True)
    if kind == "threshold_entry":
        key = draw(st.sampled_from(sorted(BEHAVIOR_MAP)) | st.text(max_size=6))
        data["class_thresholds"][key] = draw(_json_values())
        return Case(kind, "class_thresholds", _dump(data))
    if kind == "gated_entry":
        data["face_gated_classes"] = draw(st.lists(_json_values() | st.sampled_from(sorted(BEHAVIOR_MAP)), max_size=3))
        return Case(kind, "face_gated_classes", _dump(data))
    field = draw(st.sampled_from(NUMERIC_PARAMS if kind == "number" else PARAM_FIELDS))
    if kind == "drop":
        del data[field]
    else:
        data[field] = draw(st.sampled_from(HUGE_JSON)) if kind == "number" else draw(_json_values())
    return Case(kind, field, _dump(data))


@pytest.fixture(scope="module")
def params_text(folder) -> str:
    path = folder / "base-params.json"
    ConservativeParams(class_thresholds={"stop": 0.5, "wave": 0.8}, smoothing_windows=2).save(path)
    return path.read_text()


@fast(200)
@given(data=st.data())
def test_policy_params_loader_fuzzed(data, params_text, folder):
    _check(_params_spec(), data.draw(params_cases(json.loads(params_text), params_text)), folder)


@pytest.mark.stress
@slow(3000)
@given(data=st.data())
def test_policy_params_loader_fuzzed_long(data, params_text, folder):
    _check(_params_spec(), data.draw(params_cases(json.loads(params_text), params_text)), folder)


def _valid_interval(iv) -> bool:
    return (isinstance(iv, list) and len(iv) == 3 and _finite_number(iv[0]) and _finite_number(iv[1])
            and isinstance(iv[2], str) and float(iv[1]) > float(iv[0]))


def _check_ground_truth(gt) -> None:
    assert isinstance(gt, GroundTruth)
    for key, intervals in gt.timelines.items():
        assert isinstance(key, str)
        for a, b, label in intervals:
            assert isinstance(a, float) and isinstance(b, float) and isinstance(label, str)
            assert math.isfinite(a) and math.isfinite(b) and b > a


def _ground_truth_spec() -> Spec:
    return Spec(name="ground_truth", suffix=".json", load=GroundTruth.load, error=LabelingError,
                fields=frozenset({"format", "timelines"}), related=lambda f: {f}, file_level=JSON_FILE_LEVEL,
                check_valid=_check_ground_truth)


@st.composite
def ground_truth_cases(draw, text: str) -> Case:
    kind = draw(st.sampled_from(["format", "drop", "timelines", "timeline", "interval", "element", "swap",
                                 "new_key", "top", "text", "text"]))
    if kind == "text":
        return draw(text_cases(text))
    data = json.loads(text)
    if kind == "top":
        return Case(kind, None, _dump(draw(_json_values().filter(lambda v: not isinstance(v, dict)))), must_fail=True)
    if kind == "format":
        value = draw(_json_values())
        data["format"] = value
        return Case(kind, "format", _dump(data), must_fail=value != "sg-ground-truth/1", strict=True)
    if kind == "drop":
        field = draw(st.sampled_from(["format", "timelines"]))
        del data[field]
        return Case(kind, field, _dump(data), must_fail=True, strict=True)
    if kind == "timelines":
        value = draw(_json_values())
        data["timelines"] = value
        valid = isinstance(value, dict) and all(isinstance(v, list) and all(_valid_interval(i) for i in v)
                                                for v in value.values())
        return Case(kind, "timelines", _dump(data), must_fail=not valid, strict=True)
    key = draw(st.sampled_from(sorted(data["timelines"])))
    intervals = data["timelines"][key]
    i = draw(st.integers(0, len(intervals) - 1))
    if kind == "timeline":
        value = draw(_json_values())
        data["timelines"][key] = value
        valid = isinstance(value, list) and all(_valid_interval(iv) for iv in value)
    elif kind == "interval":
        value = draw(_json_values() | st.lists(_json_values(), min_size=3, max_size=3))
        intervals[i] = value
        valid = _valid_interval(value)
    elif kind == "element":
        intervals[i][draw(st.integers(0, 2))] = draw(_json_values() | st.sampled_from(HUGE_JSON))
        valid = _valid_interval(intervals[i])
    elif kind == "swap":
        intervals[i][0], intervals[i][1] = intervals[i][1], intervals[i][0]
        valid = False
    else:  # new_key: another valid timeline
        data["timelines"][draw(st.text(max_size=8))] = [[0.0, 1.0, "wave"]]
        valid = True
    return Case(kind, "timelines", _dump(data), must_fail=not valid, strict=True)


@pytest.fixture(scope="module")
def ground_truth_text(folder) -> str:
    path = folder / "base-gt.json"
    GroundTruth({"s1": [(0.0, 1.5, "idle"), (1.5, 8.0, "salute")], "s1/2": [(0.0, 3.0, "wave")]}).save(path)
    return path.read_text()


@fast(200)
@given(data=st.data())
def test_ground_truth_loader_fuzzed(data, ground_truth_text, folder):
    _check(_ground_truth_spec(), data.draw(ground_truth_cases(ground_truth_text)), folder)


@pytest.mark.stress
@slow(3000)
@given(data=st.data())
def test_ground_truth_loader_fuzzed_long(data, ground_truth_text, folder):
    _check(_ground_truth_spec(), data.draw(ground_truth_cases(ground_truth_text)), folder)


# --- no loader ever unpickles --------------------------------------------------------------------------


class _Pwn:
    """Unpickling this writes a marker file: what a malicious pickle inside a data file would do."""

    def __init__(self, marker: Path):
        self.marker = Path(marker)

    def __reduce__(self):
        return (Path.write_text, (self.marker, "unpickled"))


def test_the_pickle_payload_is_live(tmp_path):
    """Control: unpickling the payload really writes its marker, so its absence below means something."""
    marker = tmp_path / "control"
    pickle.loads(pickle.dumps(_Pwn(marker)))
    assert marker.read_text() == "unpickled"


def _object_array(marker: Path) -> np.ndarray:
    arr = np.empty((1,), dtype=object)
    arr[0] = _Pwn(marker)
    return arr


def _pickle_files(marker: Path) -> dict[str, bytes]:
    """Files of every kind a pickle can hide in, each of which would write ``marker`` if unpickled."""
    buffer = io.BytesIO()
    torch.save({"weight": torch.zeros(2), "payload": _Pwn(marker)}, buffer)
    return {
        "raw pickle": pickle.dumps({"format": "x", "payload": _Pwn(marker)}),
        ".npy object array": _npy(_object_array(marker), allow_pickle=True),
        ".npz of object arrays": _zip({"format": _npy(_object_array(marker), allow_pickle=True),
                                       "meta": _npy(_object_array(marker), allow_pickle=True)}),
        "torch.save file": buffer.getvalue(),
    }


NPZ_SPECS = ("recording_spec", "windows_spec", "traces_spec")


@pytest.mark.parametrize("spec_name", NPZ_SPECS)
def test_npz_loaders_refuse_object_members_without_unpickling(request, spec_name, tmp_path):
    """Each member in turn replaced by an object array holding the payload: refused, named, never unpickled."""
    spec: Spec = request.getfixturevalue(spec_name)
    marker = tmp_path / "marker"
    for name in sorted(spec.raw):
        members = dict(spec.raw)
        members[name] = _npy(_object_array(marker), allow_pickle=True)
        case = Case("object", name, _zip(members), must_fail=True, strict=True)
        _check(spec, case, tmp_path)
        assert not marker.exists(), f"{spec.name}: member {name!r} was unpickled"


def _all_specs(request) -> list[Spec]:
    base = request.getfixturevalue("checkpoint_base")
    return [request.getfixturevalue(n) for n in NPZ_SPECS] + [_checkpoint_spec(base), _params_spec(),
                                                               _ground_truth_spec()]


def test_no_loader_unpickles(request, tmp_path):
    marker = tmp_path / "marker"
    for spec in _all_specs(request):
        for what, payload in _pickle_files(marker).items():
            case = Case(what, None, payload, must_fail=True)
            _check(spec, case, tmp_path)
            assert not marker.exists(), f"{spec.name} unpickled a {what}"


LOADER_MODULES = ("sim.motion.recording", "sg.recognition.windows", "sg.recognition.checkpoint",
                  "sg.control.conservative", "scenarios.env.traces", "sg.adaptation.labeling.oracle",
                  "sg.adaptation.segments.store")


@pytest.mark.parametrize("module", LOADER_MODULES)
def test_loader_sources_never_unpickle(module):
    """No pickle anywhere: every np.load refuses pickles, and nothing imports pickle or calls torch.load."""
    source = inspect.getsource(importlib.import_module(module))
    assert not re.search(r"^\s*(import|from)\s+(pickle|cPickle|dill|joblib)\b", source, re.M)
    assert "torch.load(" not in source and "allow_pickle=True" not in source
    for call in re.findall(r"np\.load\(([^)]*)\)", source):
        assert "allow_pickle=False" in call, f"{module}: np.load({call}) without allow_pickle=False"


# --- the segment store: its index and its skeleton files --------------------------------------------------
#
# What ``sg-segments`` is handed: a store folder whose index or skeleton files may be damaged.

STORE_FIELDS = frozenset({"schema_version", "segment_id", "format", "body", "hands", "face", "frames_t", "clip_t",
                          "meta", "track_id", "t_start", "t_end", "predictions", "n_frames", "image_w", "image_h",
                          "clip_fps", "u", "u_entropy", "u_disagreement", "u_confidence", "skeleton_file", "clip_file"})


def _make_store(root: Path) -> Path:
    n, fps = 12, 10.0
    rng = np.random.default_rng(0)
    t = np.arange(n) / fps
    seg = Segment(segment_id="s1_a", track_id=3, t_start=0.0, t_end=float(t[-1]),
                  body=rng.uniform(0, 1, (n, 11, 3)).astype(np.float32),
                  hands=rng.uniform(0, 1, (n, 42, 3)).astype(np.float32),
                  face=rng.uniform(0, 1, (n, 3)).astype(np.float32), frames_t=t, model_version="abc",
                  predictions=("wave", "come"), u=0.4, u_terms=(0.5, 0.2, 0.1), image_size=(64, 48),
                  meta={"session": "s1"})
    frames = [np.full((48, 64, 3), 10 * i, np.uint8) for i in range(n)]
    with SegmentStore(root) as store:
        store.add(seg, frames, list(t), fps)
    return root


def _load_store_segment(root: Path):
    """What ``sg-segments`` does with a store folder it is handed: open it, list it, load a segment."""
    with SegmentStore(root, create=False) as store:
        store.records()
        return store.load("s1_a")


@pytest.fixture(scope="module")
def store_base(folder) -> Path:
    return _make_store(folder / "base-store")


def _store_spec(base: Path, member: str) -> Spec:
    """A copy of the base store with ``member`` (index.sqlite or the skeleton .npz) replaced by the payload."""

    def place(folder: Path, payload: bytes) -> tuple[Path, Path]:
        root = folder / f"store-{next(_SERIAL)}"
        shutil.copytree(base, root)
        (root / member).write_bytes(payload)
        return root, root

    return Spec(name="segment_store", load=_load_store_segment, error=SegmentStoreError, fields=STORE_FIELDS,
                related=lambda f: {f, "body", "hands", "face", "frames_t", "t_start", "t_end"},
                file_level=re.compile(r"not a readable segment index|skeleton file is (unreadable|missing)"),
                check_valid=lambda seg: isinstance(seg, Segment) or pytest.fail("not a Segment"), place=place)


def _index_edit(base: Path, sql: str, *args) -> bytes:
    """The base index with one SQL edit applied."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "index.sqlite"
        shutil.copyfile(base / "index.sqlite", path)
        db = sqlite3.connect(path)
        db.execute(sql, args)
        db.commit()
        db.close()
        return path.read_bytes()


_SCHEMA_SQL = "UPDATE store_meta SET value=? WHERE key='schema_version'"
STORE_INDEX_EDITS = [  # (label, field named, SQL, value); SQL None: whole-file damage
    ("truncated", None, None, None), ("random bytes", None, None, None), ("empty", None, None, None),
    ("schema_version=2", "schema_version", _SCHEMA_SQL, "2"),
    ("schema_version=-1", "schema_version", _SCHEMA_SQL, "-1"),
    pytest.param("schema_version='abc'", "schema_version", _SCHEMA_SQL, "abc"),
    pytest.param("schema_version=1.5", "schema_version", _SCHEMA_SQL, 1.5),
    ("t_end before t_start", "t_end", "UPDATE segments SET t_end=?", -1e9),
    ("predictions not JSON", "predictions", "UPDATE segments SET predictions=?", "{bad"),
    ("meta not an object", "meta", "UPDATE segments SET meta=?", "[1]"),
    ("segments dropped", "segment_id", "DROP TABLE segments", None),
    pytest.param("skeleton_file outside the store", "skeleton_file", "UPDATE segments SET skeleton_file=?", "../missing.npz"),
    pytest.param("track_id text", "track_id", "UPDATE segments SET track_id=?", "abc"),
    pytest.param("t_start text", "t_start", "UPDATE segments SET t_start=?", "x"),
    pytest.param("predictions a number", "predictions", "UPDATE segments SET predictions=?", "5"),
    pytest.param("n_frames text", "n_frames", "UPDATE segments SET n_frames=?", "x"),
    pytest.param("clip_fps text", "clip_fps", "UPDATE segments SET clip_fps=?", "x"),
    pytest.param("u_entropy blob", "u_entropy", "UPDATE segments SET u_entropy=?", b"\x00\x01"),
]


@pytest.mark.parametrize("label, field, sql, value", STORE_INDEX_EDITS,
                         ids=[(p.values if hasattr(p, "values") else p)[0] for p in STORE_INDEX_EDITS])
def test_segment_store_index_damage(label, field, sql, value, store_base, folder):
    index = (store_base / "index.sqlite").read_bytes()
    if sql is None:
        payload = {"truncated": index[: len(index) // 2], "random bytes": bytes(range(256)) * 16, "empty": b""}[label]
        case = Case(label, None, payload, must_fail=True)
    else:
        case = Case(label, field, _index_edit(store_base, sql) if value is None else _index_edit(store_base, sql, value))
    _check(_store_spec(store_base, "index.sqlite"), case, folder)


def _skeleton_cases():
    members = ("format", "body", "hands", "face", "frames_t", "clip_t", "meta")
    params = [(k, m) for k in ("string", "nonfinite", "drop", "shape", "member_bytes") for m in members]
    params += [pytest.param("object", m) for m in members] + [pytest.param("huge_header", m) for m in ("body", "meta")]
    params += [pytest.param(k, None) for k in ("truncate", "flip", "npy")] + [("pickle", None)]
    return params


def _skeleton_case(store_base: Path, kind: str, member: str | None) -> Case:
    skeleton = (store_base / "skeletons" / "s1_a.npz").read_bytes()
    raw = _unzip(skeleton)
    if member is None:
        payload = {"truncate": skeleton[: len(skeleton) // 2], "npy": _npy(np.zeros(3)),
                   "pickle": pickle.dumps({"format": "x"}),
                   "flip": skeleton[:300] + bytes([skeleton[300] ^ 0xFF]) + skeleton[301:]}[kind]
        return Case(kind, None, payload, must_fail=True)
    arr = np.lib.format.read_array(io.BytesIO(raw[member]), allow_pickle=False)
    members = dict(raw)
    if kind == "drop":
        del members[member]
    elif kind == "object":
        members[member] = _npy(np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
    elif kind == "string":
        members[member] = _npy(np.array("x"))
    elif kind == "nonfinite":
        members[member] = _npy(np.full(arr.shape, np.nan)) if arr.dtype.kind == "f" else raw[member]
    elif kind == "shape":
        members[member] = _npy(_reshape(arr, "extra_axis"))
    elif kind == "huge_header":
        members[member] = _huge_header(arr.dtype, (10**12,))
    else:  # member_bytes
        members[member] = b"junk"
    return Case(kind, member, _zip(members), must_fail=kind in ("drop", "object", "huge_header"))


@pytest.mark.parametrize("kind, member", _skeleton_cases())
def test_segment_store_skeleton_damage(kind, member, store_base, folder):
    case = _skeleton_case(store_base, kind, member)
    _check(_store_spec(store_base, "skeletons/s1_a.npz"), case, folder)


@pytest.mark.parametrize("member", ["index.sqlite", "skeletons/s1_a.npz"])
@fast(25)
@given(data=st.data())
def test_segment_store_whole_file_garbage(data, member, store_base, folder):
    """Truncated or random index and skeleton files: the store names the damaged file."""
    payload = (store_base / member).read_bytes()
    kinds = ("truncate", "random") if member == "index.sqlite" else ("random", "pickle")
    _check(_store_spec(store_base, member), data.draw(file_cases(payload, kinds)), folder)
