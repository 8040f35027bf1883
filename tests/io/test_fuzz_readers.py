"""Fuzzed file readers: anything wrong with a file is a one-line ValueError naming the file.

Every reader (`load_detections` for npz, MOT and COCO, `load_track` for JSON, MOT and CSV,
`load_objects`, `mhekf_jax.eval.mot.read_mot`, `load_groundtruth` for OTB, MOT and DAVIS) is
fed random bytes, and valid files with one line mangled (a field deleted, replaced by junk,
nan, inf or a huge number, a truncated line, a field too many), JSON documents with one value
of the wrong type, truncated or corrupted npz archives and npz files with an array missing or
mis-shaped. Each must either read the file or raise a `ValueError` whose single-line message
names the file and, for a mangled line of a text format, that line; never another exception
(KeyError, IndexError, TypeError, UnicodeDecodeError, BadZipFile, OverflowError, ...) nor a
NumPy warning (warnings are errors here). Hypothesis runs derandomized, without a database,
with few examples, so the file is reproducible and quick.
"""

from __future__ import annotations

import atexit
import io
import json
import shutil
import tempfile
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mhekf_jax.core.detections import Detections
from mhekf_jax.data.groundtruth import load_groundtruth
from mhekf_jax.eval.mot import read_mot
from mhekf_jax.io import (
    load_detections,
    load_objects,
    read_seqinfo,
    save_detections,
    save_objects,
)
from mhekf_jax.io.tracks import TrackRecord, load_track, save_track

IMAGE = (640, 480)

FUZZ = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

_DIR = Path(tempfile.mkdtemp(prefix="mhekf-fuzz-"))
atexit.register(shutil.rmtree, _DIR, ignore_errors=True)


def _file(name: str, data: bytes) -> Path:
    """``data`` as ``_DIR/name/name``: a folder per reader, so that no reader finds another's
    file beside its own (a MOT det.txt looks for a seqinfo.ini there)."""
    path = _DIR / name / name
    path.parent.mkdir(exist_ok=True)
    path.write_bytes(data)
    return path


def _read_expecting_value_error(read, path: Path, line: int | None = None):
    """Read; the only allowed failure is a one-line ValueError naming ``path`` (and ``line``)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            read(path)
        except ValueError as e:
            msg = str(e)
            assert str(path) in msg, f"the message does not name the file: {msg!r}"
            assert "\n" not in msg, f"not one line: {msg!r}"
            if line is not None:
                assert f"line {line}" in msg, f"the message does not name line {line}: {msg!r}"
            return msg
    return None


# -- valid files to mangle ------------------------------------------------------------------


def _dets() -> Detections:
    boxes = np.array(
        [
            [[100.5, 200.25, 30.0, 60.0], [10.0, 20.0, 4.0, 8.0]],
            [[101.0, 201.0, 30.0, 60.0], [0.0, 0.0, 0.0, 0.0]],
            [[102.5, 202.0, 31.0, 61.0], [300.0, 100.0, 20.0, 20.0]],
        ]
    )
    scores = np.array([[0.9, 0.4], [0.8, 0.0], [0.7, 1.0]])
    valid = np.array([[1, 1], [1, 0], [1, 1]], bool)
    return Detections.from_arrays(boxes, scores, valid, image_size=IMAGE, fps=25.0, query="p")


def _record() -> TrackRecord:
    box = np.array([[10.0, 20.0, 4.0, 6.0], [np.nan] * 4, [12.0, 21.0, 4.0, 6.0]])
    cov = np.stack([np.eye(4), np.full((4, 4), np.nan), 2 * np.eye(4)])
    weights = np.array([[0.7, 0.3], [0.0, 0.0], [1.0, 0.0]])
    return TrackRecord(
        box,
        cov,
        np.array([True, False, True]),
        np.array([2, 0, 1]),
        mixture_box=box.copy(),
        weights=weights,
        det_index=np.array([[0, -1], [-1, -1], [1, -1]]),
        parent=np.array([[-1, -1], [-1, -1], [0, -1]]),
        log_evidence=np.array([0.0, 0.0, -1.5]),
        metadata={"query": "p"},
    )


def _objects():
    from mhekf_jax.analysis.objects import Objects

    box = np.array([[[10.0, 20, 4, 6], [50, 60, 8, 8]], [[11.0, 20, 4, 6], [np.nan] * 4]])
    return Objects(
        box,
        np.array([[1, 2], [1, -1]]),
        np.array([[0.9, 0.6], [0.8, 0.0]]),
        np.array([[True, True], [True, False]]),
        np.array([[True, True], [True, False]]),
        np.array([[0, 1], [0, -1]]),
    )


SEEDS: dict[str, bytes] = {
    "dets-mot.txt": b"1,-1,85.5,170.25,30,60,0.9,-1,-1,-1\n1,-1,8,16,4,8,0.4,-1,-1,-1\n"
    b"2,-1,86,171,30,60,0.8,-1,-1,-1\n3,-1,87,171.5,31,61,0.7,-1,-1,-1\n",
    "read-mot.txt": b"1,1,10,20,30,40,1,-1,-1,-1\n2,1,12,20,30,40\n2,2,50,60,10,10,0.5,\n",
    "gt-otb.txt": b"10,20,4,8\n11,20,4,8\n0,0,0,0\n12,21,4,8\n",
    "gt-mot.txt": b"1,1,10,20,30,40,1,-1,-1,-1\n2,1,12,20,30,40,1,-1,-1,-1\n1,2,5,5,5,5,0,-1\n",
    "gt-guess.txt": b"10,20,4,8\n11,20,4,8\n",
    "seqinfo.ini": b"[Sequence]\nname=X\nimWidth=640\nimHeight=480\nframeRate=25\nseqLength=9\n",
}


def _build_seeds() -> None:
    d, rec = _dets(), _record()
    SEEDS["dets-coco.json"] = save_detections(d, _DIR / "seed-d.json").read_bytes()
    for ext in ("json", "txt", "csv"):
        save_track(rec, _DIR / f"seed-t.{ext}")
        SEEDS[f"track.{ext}"] = (_DIR / f"seed-t.{ext}").read_bytes()
    for ext in ("json", "txt"):
        save_objects(_objects(), _DIR / f"seed-o.{ext}")
        SEEDS[f"objects.{ext}"] = (_DIR / f"seed-o.{ext}").read_bytes()
    save_detections(d, _DIR / "seed-d.npz")


_build_seeds()

READERS = {
    "dets-mot.txt": lambda p: load_detections(p, image_size=IMAGE),
    "dets-coco.json": lambda p: load_detections(p, image_size=IMAGE),
    "dets.npz": load_detections,
    "track.json": load_track,
    "track.txt": load_track,
    "track.csv": load_track,
    "objects.json": load_objects,
    "objects.txt": load_objects,
    "read-mot.txt": read_mot,
    "gt-otb.txt": lambda p: load_groundtruth(p, format="otb"),
    "gt-mot.txt": lambda p: load_groundtruth(p, target_id=1),
    "gt-guess.txt": load_groundtruth,  # the format guessed from the first line
    "seqinfo.ini": read_seqinfo,
}
LINE_FORMATS = [  # text formats read line by line: a mangled line must be named
    "dets-mot.txt",
    "track.txt",
    "track.csv",
    "objects.txt",
    "read-mot.txt",
    "gt-otb.txt",
    "gt-mot.txt",
]
JSON_FORMATS = ["dets-coco.json", "track.json", "objects.json"]


def test_every_seed_file_reads():
    """The unmangled files are valid: what the fuzzing changes is what makes them fail."""
    for name, read in READERS.items():
        data = (_DIR / "seed-d.npz").read_bytes() if name == "dets.npz" else SEEDS[name]
        assert _read_expecting_value_error(read, _file(name, data)) is None, name


# -- random bytes ---------------------------------------------------------------------------

_RANDOM = st.one_of(
    st.binary(max_size=300),
    st.text(max_size=200).map(lambda s: s.encode("utf-8")),
    st.binary(max_size=200).map(lambda b: b"\xef\xbb\xbf" + b),  # a BOM, then anything
    st.binary(max_size=200).map(lambda b: b"PK\x03\x04" + b),  # looks like a zip
    st.binary(max_size=200).map(lambda b: b"\x93NUMPY" + b),  # looks like a .npy
)


@pytest.mark.parametrize("name", list(READERS))
@FUZZ
@given(data=_RANDOM)
def test_random_bytes_are_a_value_error_naming_the_file(name, data):
    _read_expecting_value_error(READERS[name], _file(name, data))


# -- text formats: one line mangled ---------------------------------------------------------

JUNK = st.sampled_from(
    [
        "",
        " ",
        "nan",
        "-nan",
        "inf",
        "-inf",
        "Infinity",
        "1e309",
        "-1e309",
        "1e308",
        "-1e308",
        "1e18",
        "4294967296",
        "9" * 400,
        "1e-400",
        "-0",
        "1",
        "2",
        "0.5",
        "-1",
        "2.5",
        "abc",
        "0x10",
        "1_0",
        "١٢",
        "\x00",
        '"1"',
        "None",
        "true",
        "1,2",
    ]
)


@st.composite
def _mangled_line(draw, name: str):
    lines = SEEDS[name].decode("utf-8").splitlines()
    n = draw(st.integers(0, len(lines) - 1))
    fields = lines[n].split(",")
    k = draw(st.integers(0, len(fields) - 1))
    how = draw(st.sampled_from(["delete", "replace", "truncate", "extra", "duplicate"]))
    if how == "delete":
        del fields[k]
        line = ",".join(fields)
    elif how == "replace":
        fields[k] = draw(JUNK)
        line = ",".join(fields)
    elif how == "truncate":
        line = lines[n][: draw(st.integers(0, max(len(lines[n]) - 1, 0)))]
    elif how == "extra":
        fields.insert(k, draw(JUNK))
        line = ",".join(fields)
    else:
        line = ",".join(fields[: k + 1] * 3)
    lines[n] = line
    return "\n".join(lines) + "\n", n + 1


@pytest.mark.parametrize("name", LINE_FORMATS)
@FUZZ
@given(data=st.data())
def test_a_mangled_line_is_a_value_error_naming_the_file_and_line(name, data):
    text, line = data.draw(_mangled_line(name))
    blank = not text.splitlines()[line - 1].strip()  # a line mangled away to nothing is skipped
    _read_expecting_value_error(
        READERS[name], _file(name, text.encode("utf-8")), None if blank else line
    )


# -- JSON: one value of the wrong type, or a truncated document -----------------------------

_JSON_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**30), 10**30),
    st.sampled_from([10**400, -(10**400), 0.5, -1, float("nan"), float("inf"), 1e308]),
    st.text(max_size=5),
    st.just([]),
    st.just({}),
    st.lists(st.integers(-3, 3), max_size=5),
    st.just([[1, 2, 3, 4]]),
    st.just({"a": 1}),
)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, (*prefix, i))


def _replace(obj, path, value):
    if not path:
        return value
    obj = json.loads(json.dumps(obj))
    node = obj
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return obj


@pytest.mark.parametrize("name", JSON_FORMATS)
@FUZZ
@given(data=st.data())
def test_a_json_value_of_the_wrong_type_is_a_value_error_naming_the_file(name, data):
    doc = json.loads(SEEDS[name])
    paths = list(_paths(doc))
    path = data.draw(st.sampled_from(paths))
    how = data.draw(st.sampled_from(["replace", "delete", "truncate"]))
    if how == "truncate":
        text = SEEDS[name].decode("utf-8")
        text = text[: data.draw(st.integers(0, len(text) - 1))]
    elif how == "delete" and path:
        parent = _replace(doc, (), doc)
        node = parent
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
        text = json.dumps(parent)
    else:
        text = json.dumps(_replace(doc, path, data.draw(_JSON_VALUES)))
    _read_expecting_value_error(READERS[name], _file(name, text.encode("utf-8")))


# -- npz: truncated, corrupted, an array missing or mis-shaped ------------------------------


def _npz_arrays() -> dict[str, np.ndarray]:
    with np.load(_DIR / "seed-d.npz") as z:
        return {k: z[k] for k in z.files}


_BAD_ARRAYS = st.sampled_from(
    [
        np.zeros((2,)),
        np.zeros((3, 2)),
        np.zeros((3, 5, 4)),
        np.zeros((0, 2, 4)),
        np.zeros((3, 2, 3)),
        np.array("text"),
        np.array(["a", "b"]),
        np.array(np.nan),
        np.array(np.inf),
        np.array(1e300),
        np.array(-(2**62), dtype=np.int64),
        np.array([[1, 2], [3, 4]]),
        np.array(b"bytes"),
        np.zeros((3, 2), dtype=complex),
        np.array(True),
        np.zeros((), dtype="datetime64[s]"),
    ]
)


@FUZZ
@given(data=st.data())
def test_a_broken_npz_is_a_value_error_naming_the_file(data):
    arrays = _npz_arrays()
    how = data.draw(st.sampled_from(["truncate", "corrupt", "missing", "misshaped"]))
    raw = (_DIR / "seed-d.npz").read_bytes()
    if how == "truncate":
        blob = raw[: data.draw(st.integers(0, len(raw) - 1))]
    elif how == "corrupt":
        blob = bytearray(raw)
        for _ in range(data.draw(st.integers(1, 8))):
            blob[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
        blob = bytes(blob)
    else:
        key = data.draw(st.sampled_from(sorted(arrays)))
        if how == "missing":
            del arrays[key]
        else:
            arrays[key] = data.draw(_BAD_ARRAYS)
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        blob = buf.getvalue()
    _read_expecting_value_error(load_detections, _file("dets.npz", blob))


def test_an_npz_holding_a_pickled_object_is_a_value_error():
    arrays = _npz_arrays()
    arrays["boxes"] = np.array([{"a": 1}], dtype=object)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    assert "dets.npz" in _read_expecting_value_error(
        load_detections, _file("dets.npz", buf.getvalue())
    )


def test_an_npz_that_is_a_zip_of_something_else_is_a_value_error():
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("boxes.npy", b"not an array")
    assert _read_expecting_value_error(load_detections, _file("dets.npz", buf.getvalue()))


# -- what longer fuzzing runs found, kept as fixed examples ---------------------------------


def _json_with(name: str, path: tuple, value) -> bytes:
    return json.dumps(_replace(json.loads(SEEDS[name]), path, value)).encode("utf-8")


def _line_replaced(name: str, line: int, field: int, value: str) -> bytes:
    lines = SEEDS[name].decode("utf-8").splitlines()
    fields = lines[line - 1].split(",")
    fields[field] = value
    lines[line - 1] = ",".join(fields)
    return ("\n".join(lines) + "\n").encode("utf-8")


FOUND = {  # name -> (reader, file content, the line the message must name)
    "objects-not-utf8": ("objects.json", b"\x80", None),  # UnicodeDecodeError
    "objects-mot-not-utf8": ("objects.txt", b"\x80", None),
    "objects-mot-frame-1e18": (
        "objects.txt",
        _line_replaced("objects.txt", 1, 0, "1e18"),
        1,
    ),  # a list of 10**18 frames
    "track-weights-null": (
        "track.json",
        _json_with("track.json", ("frames", 0, "hypotheses", "weight"), None),
        None,
    ),  # TypeError
    "track-mot-second-id": (
        "track.txt",
        _line_replaced("track.txt", 1, 1, "8"),
        1,
    ),  # named line 2 only
    "track-csv-huge-n-active": (
        "track.csv",
        _line_replaced("track.csv", 2, 2, "9" * 400),
        2,
    ),  # Overflow
    "coco-fps-huge-int": (
        "dets-coco.json",
        _json_with("dets-coco.json", ("info", "fps"), 10**400),
        None,
    ),  # OverflowError
    "coco-frames-1e12": (
        "dets-coco.json",
        _json_with("dets-coco.json", ("info", "num_frames"), 10**12),
        None,
    ),  # MemoryError (an allocation of 10**12 frames)
    "seqinfo-no-section": ("seqinfo.ini", b"\x00", None),  # a message of three lines
}


@pytest.mark.parametrize("case", list(FOUND))
def test_inputs_found_by_fuzzing_are_value_errors(case):
    name, data, line = FOUND[case]
    assert _read_expecting_value_error(READERS[name], _file(name, data), line) is not None


# -- DAVIS: a mask that is no image ---------------------------------------------------------


def _png_mask() -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    mask = np.zeros((12, 16), np.uint8)
    mask[3:8, 4:10] = 1
    Image.fromarray(mask, mode="L").save(buf, format="PNG")
    return buf.getvalue()


_PNG = _png_mask()


@st.composite
def _broken_png(draw):
    how = draw(st.sampled_from(["random", "truncate", "corrupt"]))
    if how == "random":
        return b"\x89PNG\r\n\x1a\n" + draw(st.binary(max_size=200))
    if how == "truncate":
        return _PNG[: draw(st.integers(0, len(_PNG) - 1))]
    blob = bytearray(_PNG)
    for _ in range(draw(st.integers(1, 6))):
        blob[draw(st.integers(8, len(_PNG) - 1))] = draw(st.integers(0, 255))
    return bytes(blob)


def _davis(data: bytes) -> str | None:
    folder = _DIR / "davis"
    folder.mkdir(exist_ok=True)
    mask = folder / "00000.png"
    mask.write_bytes(data)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            load_groundtruth(folder)
        except ValueError as e:
            assert str(mask) in str(e) and "\n" not in str(e)
            return str(e)
    return None


@FUZZ
@given(data=_broken_png())
def test_a_davis_mask_that_is_not_an_image_is_a_value_error(data):
    _davis(data)


def test_a_davis_mask_with_a_truncated_header_is_a_value_error():
    assert _davis(_PNG[:8] + b"\x00\x00\x00\x00" + _PNG[12:]) is not None  # PIL: ValueError
