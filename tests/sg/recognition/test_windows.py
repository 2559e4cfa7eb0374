"""sg-windows/1 dataset: round trip, validation errors naming file and field, slicing."""

import numpy as np
import pytest

from sg.recognition.windows import WindowDataset, WindowDatasetError, slice_windows


def _dataset(n=6, t=16, seed=0):
    rng = np.random.default_rng(seed)
    body = np.concatenate([rng.uniform(0, 640, (n, t, 11, 2)), rng.uniform(0, 1, (n, t, 11, 1))], -1)
    hands = np.concatenate([rng.uniform(0, 640, (n, t, 42, 2)), rng.uniform(0, 1, (n, t, 42, 1))], -1)
    face = np.concatenate([rng.uniform(-1, 1, (n, t, 2)), rng.uniform(0, 1, (n, t, 1))], -1)
    return WindowDataset(body, hands, face, np.arange(n) % 3, [f"s{i % 2}" for i in range(n)],
                         [f"clip{i // 2}" for i in range(n)], ("come", "wave", "stop"), (640, 480), {"source": "test"})


def test_round_trip_is_exact_and_atomic(tmp_path):
    ds = _dataset()
    path = tmp_path / "w.npz"
    ds.save(path)
    back = WindowDataset.load(path)
    assert back.sha256() == ds.sha256()
    assert back.classes == ds.classes and back.image_size == (640, 480) and back.meta == {"source": "test"}
    assert [p.name for p in tmp_path.iterdir()] == ["w.npz"]


def _resave(path, **override):
    with np.load(path) as z:
        fields = {k: z[k] for k in z.files}
    fields.update(override)
    np.savez(path, **fields)


@pytest.mark.parametrize("field,value,needle", [
    ("body", "nan", "body"),
    ("hands", "conf", "hands"),
    ("format", np.array("sg-windows/0"), "format"),
    ("label", np.array([0, 1, 2, 0, 1, 7]), "label"),
    ("hands", np.zeros((6, 16, 21, 3), np.float32), "hands"),
])
def test_bad_fields_name_file_and_field(tmp_path, field, value, needle):
    path = tmp_path / "bad.npz"
    _dataset().save(path)
    with np.load(path) as z:
        arr = z[field].copy()
    if isinstance(value, str) and value == "nan":
        arr[0, 0, 0, 0] = np.nan
        value = arr
    elif isinstance(value, str) and value == "conf":
        arr[1, 2, 3, 2] = 1.5
        value = arr
    _resave(path, **{field: value})
    with pytest.raises(WindowDatasetError) as err:
        WindowDataset.load(path)
    assert "bad.npz" in str(err.value) and needle in str(err.value)


def test_truncated_and_missing(tmp_path):
    path = tmp_path / "t.npz"
    _dataset().save(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(WindowDatasetError, match="t.npz"):
        WindowDataset.load(path)
    with pytest.raises(WindowDatasetError, match="not found"):
        WindowDataset.load(tmp_path / "nope.npz")


def test_slice_windows_counts_and_offsets():
    f = 40
    body = np.zeros((f, 11, 3), np.float32)
    body[:, 0, 0] = np.arange(f)
    b, h, fa = slice_windows(body, np.zeros((f, 42, 3)), np.zeros((f, 3)), T=16, stride=8)
    assert b.shape == (4, 16, 11, 3) and h.shape == (4, 16, 42, 3) and fa.shape == (4, 16, 3)
    assert b[1, 0, 0, 0] == 8 and b[3, -1, 0, 0] == 39
    assert slice_windows(body[:10], np.zeros((10, 42, 3)), np.zeros((10, 3)))[0].shape == (0, 16, 11, 3)
    with pytest.raises(ValueError):
        slice_windows(body, np.zeros((39, 42, 3)), np.zeros((40, 3)))


def test_subset_and_concat():
    ds = _dataset()
    sub = ds.subset(ds.subject == "s0")
    assert len(sub) == 3 and set(sub.subject) == {"s0"}
    both = WindowDataset.concat([sub, ds.subset(ds.subject == "s1")])
    assert len(both) == 6
    other = WindowDataset(ds.body, ds.hands, ds.face, ds.label, ds.subject, ds.clip, ("a", "b", "c"))
    with pytest.raises(WindowDatasetError, match="classes"):
        WindowDataset.concat([ds, other])
