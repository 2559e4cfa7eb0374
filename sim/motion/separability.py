"""How separable are the generated gestures? Leave-participant-out accuracy of simple baselines.

Each take is seen by a simple pinhole camera at the greeter's head height (1.26 m, slightly
pitched down, 640 x 480, focal 460 px) from 2-2.5 m, with the participant roughly facing it;
2D keypoints get Gaussian noise; 16-frame windows (stride 8) are cut from the stroke phases.
Features are the 11 upper-body + 42 hand joints, centred on the shoulders and scaled by the
shoulder width of each window. Three classifiers are scored leave-one-participant-out:
1-nearest-neighbour, a ridge (least-squares) linear classifier, and as a "trivial feature"
check a nearest-neighbour on the mean wrist positions alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from sg.core.skeleton import HRI_LAYOUT
from sim.motion.gestures import GESTURES, perform
from sim.motion.participants import make_pool
from sim.motion.recording import Recording


@dataclass(frozen=True)
class CameraConfig:
    """A pinhole camera looking along +x from the origin, like the G1 head camera."""

    height_m: float = 1.26
    pitch_down_rad: float = 0.10
    width: int = 640
    height: int = 480
    focal_px: float = 460.0


@dataclass(frozen=True)
class SeparabilityConfig:
    """What to measure: pool, takes, viewing and noise, window cutting."""

    pool: str = "lab"
    takes: int = 3
    classes: tuple[str, ...] = GESTURES
    camera: CameraConfig = field(default_factory=CameraConfig)
    distance_m: tuple[float, float] = (2.0, 2.5)
    bearing_rad: float = 0.15          # |bearing| of the person off the optical axis, at most
    facing_rad: float = 0.25           # |rotation| away from facing the camera, at most
    noise_px: float = 2.0              # body keypoints; hands get 1.5x
    window: int = 16
    stride: int = 8
    ridge: float = 10.0
    seed: int = 0


def project(points: np.ndarray, camera: CameraConfig) -> np.ndarray:
    """(..., 2) pixel coordinates of (..., 3) world points (camera at (0, 0, height) looking +x)."""
    c, s = np.cos(camera.pitch_down_rad), np.sin(camera.pitch_down_rad)
    forward = np.array([c, 0.0, -s])
    right = np.array([0.0, -1.0, 0.0])
    down = np.array([-s, 0.0, -c])
    rel = points - np.array([0.0, 0.0, camera.height_m])
    depth = np.maximum(rel @ forward, 1e-3)
    u = camera.width / 2 + camera.focal_px * (rel @ right) / depth
    v = camera.height / 2 + camera.focal_px * (rel @ down) / depth
    return np.stack([u, v], -1)


def place(rec: Recording, distance: float, bearing: float, facing: float) -> np.ndarray:
    """(T, 133, 3) world keypoints of a recording standing at (distance, bearing), facing the camera."""
    yaw = np.pi + bearing + facing
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    where = np.array([distance * np.cos(bearing), distance * np.sin(bearing), 0.0])
    return rec.joints.astype(np.float64) @ rot.T + where


def windows_of(rec: Recording, pixels: np.ndarray, window: int, stride: int) -> np.ndarray:
    """(n, window, 53, 2) windows of the layout's joints lying inside the recording's stroke phases."""
    joints = list(HRI_LAYOUT.body.indices) + list(HRI_LAYOUT.hands.indices)
    selected = pixels[:, joints]
    out = []
    for start_s, end_s in rec.phases:
        first, last = int(np.ceil(start_s * rec.fps)), int(np.floor(end_s * rec.fps))
        for begin in range(first, last - window + 2, stride):
            out.append(selected[begin:begin + window])
    return np.asarray(out).reshape(-1, window, len(joints), 2)


def normalise(windows: np.ndarray) -> np.ndarray:
    """Centre each window on its mean shoulder midpoint and scale by its mean shoulder width."""
    shoulders = windows[:, :, 5:7]
    centre = shoulders.mean(axis=(1, 2), keepdims=True)
    width = np.linalg.norm(shoulders[:, :, 0] - shoulders[:, :, 1], axis=-1).mean(axis=1)
    return (windows - centre) / width[:, None, None, None]


@dataclass(frozen=True)
class Dataset:
    """Normalised windows with labels and participants."""

    windows: np.ndarray     # (N, T, 53, 2)
    label: np.ndarray       # (N,) class index
    subject: np.ndarray     # (N,) participant id
    classes: tuple[str, ...]


def make_dataset(config: SeparabilityConfig, progress: bool = False) -> Dataset:
    """Perform, place, project, add noise and cut windows for every participant, class and take."""
    rng = np.random.default_rng(config.seed)
    noise = np.full(53, config.noise_px)
    noise[11:] *= 1.5
    windows, labels, subjects = [], [], []
    jobs = [(p, c, k) for p in make_pool(config.pool) for c in range(len(config.classes)) for k in range(config.takes)]
    for person, c, take in tqdm(jobs, desc="separability", unit="take", disable=not progress):
        rec = perform(person, config.classes[c], take)
        world = place(rec, rng.uniform(*config.distance_m), rng.uniform(-1, 1) * config.bearing_rad,
                      rng.uniform(-1, 1) * config.facing_rad)
        cut = windows_of(rec, project(world, config.camera), config.window, config.stride)
        cut = cut + rng.normal(0.0, 1.0, cut.shape) * noise[None, None, :, None]
        windows.append(normalise(cut))
        labels += [c] * len(cut)
        subjects += [person.participant_id] * len(cut)
    return Dataset(np.concatenate(windows), np.asarray(labels), np.asarray(subjects), tuple(config.classes))


def _features(windows: np.ndarray) -> np.ndarray:
    """Every other frame of the normalised window plus its mean frame-to-frame motion."""
    motion = np.abs(np.diff(windows, axis=1)).mean(axis=1)
    return np.concatenate([windows[:, ::2].reshape(len(windows), -1), 4.0 * motion.reshape(len(windows), -1)], axis=1)


def _wrist_features(windows: np.ndarray) -> np.ndarray:
    """The trivial baseline: where the two wrists are on average (4 numbers)."""
    return windows[:, :, 9:11].mean(axis=1).reshape(len(windows), -1)


def _nearest(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray) -> np.ndarray:
    mean, std = train_x.mean(0), train_x.std(0) + 1e-6
    a, b = (train_x - mean) / std, (test_x - mean) / std
    dist = (b ** 2).sum(1)[:, None] - 2.0 * b @ a.T + (a ** 2).sum(1)[None, :]
    return train_y[np.argmin(dist, axis=1)]


def _ridge(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray, classes: int, ridge: float) -> np.ndarray:
    mean, std = train_x.mean(0), train_x.std(0) + 1e-6
    a = np.hstack([(train_x - mean) / std, np.ones((len(train_x), 1))])
    b = np.hstack([(test_x - mean) / std, np.ones((len(test_x), 1))])
    target = np.eye(classes)[train_y]
    if a.shape[0] < a.shape[1]:   # fewer windows than features: solve the (identical) dual problem
        scores = b @ (a.T @ np.linalg.solve(a @ a.T + ridge * np.eye(a.shape[0]), target))
    else:
        scores = b @ np.linalg.solve(a.T @ a + ridge * np.eye(a.shape[1]), a.T @ target)
    return np.argmax(scores, axis=1)


@dataclass(frozen=True)
class Result:
    """Per-classifier fold accuracies and confusion matrices (rows true, columns predicted)."""

    classes: tuple[str, ...]
    subjects: tuple[str, ...]
    accuracy: dict[str, np.ndarray]     # classifier -> (folds,)
    confusion: dict[str, np.ndarray]    # classifier -> (K, K) counts
    windows: int


def evaluate(data: Dataset, ridge: float = 10.0) -> Result:
    """Leave-one-participant-out accuracy of 1-NN, ridge and the wrist-only 1-NN."""
    k = len(data.classes)
    subjects = tuple(sorted(set(data.subject.tolist())))
    full, wrists = _features(data.windows), _wrist_features(data.windows)
    classifiers = {
        "nearest_neighbour": lambda tr, te: _nearest(full[tr], data.label[tr], full[te]),
        "ridge_linear": lambda tr, te: _ridge(full[tr], data.label[tr], full[te], k, ridge),
        "wrist_only_nn": lambda tr, te: _nearest(wrists[tr], data.label[tr], wrists[te]),
    }
    accuracy = {name: [] for name in classifiers}
    confusion = {name: np.zeros((k, k), np.int64) for name in classifiers}
    for subject in subjects:
        test = data.subject == subject
        for name, classify in classifiers.items():
            predicted = classify(~test, test)
            accuracy[name].append(float(np.mean(predicted == data.label[test])))
            np.add.at(confusion[name], (data.label[test], predicted), 1)
    return Result(data.classes, subjects, {n: np.asarray(a) for n, a in accuracy.items()}, confusion, len(data.label))


def run(config: SeparabilityConfig = SeparabilityConfig(), progress: bool = False) -> Result:
    """Build the dataset and evaluate it."""
    return evaluate(make_dataset(config, progress=progress), ridge=config.ridge)


def report(result: Result) -> str:
    """A readable Markdown summary: accuracy per classifier, per-class recall and the worst confusions."""
    lines = [f"{result.windows} windows, {len(result.classes)} classes, leave-one-participant-out over {len(result.subjects)} participants", ""]
    lines.append("| classifier | accuracy mean ± std over folds | min fold |")
    lines.append("|---|---|---|")
    for name, acc in result.accuracy.items():
        lines.append(f"| {name} | {100 * acc.mean():.1f}% ± {100 * acc.std():.1f} | {100 * acc.min():.1f}% |")
    for name in ("nearest_neighbour", "ridge_linear"):
        conf = result.confusion[name]
        recall = np.diag(conf) / np.maximum(conf.sum(1), 1)
        lines += ["", f"{name}: per-class recall " + ", ".join(f"{c} {100 * r:.0f}%" for c, r in zip(result.classes, recall))]
        off = [(conf[i, j], result.classes[i], result.classes[j]) for i in range(len(conf)) for j in range(len(conf)) if i != j and conf[i, j]]
        worst = sorted(off, reverse=True)[:6]
        lines.append(f"{name}: most frequent confusions (true -> predicted: windows) " + ", ".join(f"{a} -> {b}: {n}" for n, a, b in worst))
    return "\n".join(lines)
