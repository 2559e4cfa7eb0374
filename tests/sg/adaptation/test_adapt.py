"""sg.adaptation.adapt: K -> K_new expansion keeps old logits, clip metrics, and a gate that refuses forgetting."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sg.adaptation.adapt import (AdaptationError, ClipMetrics, clip_metrics, clip_predictions, expand_classifier, gate,
                      remap_labels, window_probabilities)
from sg.core.skeleton import HRI_LAYOUT
from sg.core.types import ALL_CLASSES, ORIGINAL_CLASSES
from sg.recognition.features import encode
from sg.recognition.model import DualStreamGCN, ModelConfig
from sg.recognition.windows import WindowDataset

torch.set_num_threads(1)


def random_windows(n: int, classes=ALL_CLASSES, seed: int = 0, per_clip: int = 2) -> WindowDataset:
    rng = np.random.default_rng(seed)
    body = np.concatenate([rng.uniform(100, 500, (n, 16, 11, 2)), rng.uniform(0.3, 1, (n, 16, 11, 1))], -1)
    hands = np.concatenate([rng.uniform(100, 500, (n, 16, 42, 2)), rng.uniform(0.3, 1, (n, 16, 42, 1))], -1)
    face = np.concatenate([rng.uniform(-1, 1, (n, 16, 2)), rng.uniform(0, 1, (n, 16, 1))], -1)
    label = rng.integers(0, len(classes), n)
    clip = np.array([f"c{i // per_clip}" for i in range(n)])
    label = label[np.arange(n) // per_clip * per_clip]  # one label per clip
    return WindowDataset(body, hands, face, label, np.array(["p"] * n), clip, classes)


def small_model(k: int, seed: int = 0) -> DualStreamGCN:
    torch.manual_seed(seed)
    m = DualStreamGCN(ModelConfig.small(), k)
    with torch.no_grad():  # non-trivial heads, as after training
        for h in (m.fused_head, m.body_head, m.hand_head):
            h.weight.normal_(0, 0.5)
            h.bias.normal_(0, 0.5)
    return m.eval()


def test_expansion_leaves_old_logits_unchanged_before_fine_tuning():
    base = small_model(7)
    # A shuffled new vocabulary: old classes are found by name, not by position.
    new_vocab = ("handshake", "come", "wave", "salute", "stop", "phone_call", "occupied", "idle", "scratch_head", "thumbs_up")
    expanded = expand_classifier(base, ORIGINAL_CLASSES, new_vocab).eval()
    assert expanded.num_classes == 10
    data = random_windows(6, ORIGINAL_CLASSES)
    feats = encode(torch.from_numpy(data.body), torch.from_numpy(data.hands), torch.from_numpy(data.face), HRI_LAYOUT)
    with torch.no_grad():
        old = base(*feats)
        new = expanded(*feats)
    cols = [new_vocab.index(c) for c in ORIGINAL_CLASSES]
    for a, b in zip(old, new):
        torch.testing.assert_close(b[:, cols], a, rtol=0, atol=1e-6)
    # New rows are freshly initialised (small), not copies of an old row.
    w = expanded.fused_head.weight.detach()
    assert float(w[new_vocab.index("salute")].abs().max()) < 0.1
    assert expanded.fused_head.bias[new_vocab.index("salute")] == 0


def test_expansion_refuses_a_vocabulary_that_drops_classes():
    with pytest.raises(AdaptationError, match="lacks old class"):
        expand_classifier(small_model(7), ORIGINAL_CLASSES, ALL_CLASSES[1:])
    with pytest.raises(AdaptationError, match="old class names"):
        expand_classifier(small_model(7), ALL_CLASSES, ALL_CLASSES)


def test_remap_labels_moves_indices_by_name():
    data = random_windows(8, ORIGINAL_CLASSES)
    vocab = tuple(reversed(ALL_CLASSES))
    out = remap_labels(data, vocab)
    assert [vocab[i] for i in out.label] == [ORIGINAL_CLASSES[i] for i in data.label]
    with pytest.raises(AdaptationError, match="not in"):
        remap_labels(random_windows(40, ALL_CLASSES), ORIGINAL_CLASSES, source="x.npz")


def test_clip_vote_and_tie_break():
    probs = np.array([[0.6, 0.4, 0], [0.1, 0.9, 0], [0.55, 0.45, 0], [0, 0.2, 0.8], [0, 0.3, 0.7], [0.9, 0.1, 0]])
    ids, pred = clip_predictions(probs, np.array(["b", "b", "b", "a", "a", "c"]))
    assert ids.tolist() == ["b", "a", "c"] and pred.tolist() == [0, 2, 0]
    tie_ids, tie = clip_predictions(np.array([[0.51, 0.49], [0.2, 0.8]]), np.array(["x", "x"]))
    assert tie.tolist() == [1]  # one vote each; mean probability favours class 1


def test_clip_metrics_groups():
    classes = ("a", "b", "n")
    data = WindowDataset(np.full((4, 16, 11, 3), 0.5), np.full((4, 16, 42, 3), 0.5), np.zeros((4, 16, 3)),
                         np.array([0, 1, 2, 2]), np.array(["p"] * 4), np.array(["1", "2", "3", "4"]), classes)
    probs = np.eye(3)[[0, 0, 2, 1]]
    m = clip_metrics(probs, data, original=("a", "b"))
    assert (m.clips, m.accuracy, m.original_accuracy, m.new_accuracy) == (4, 0.5, 0.5, 0.5)
    assert m.per_class == {"a": 1.0, "b": 0.0, "n": 0.5}
    assert m.macro_f1 == pytest.approx(np.mean([2 / 3, 0.0, 2 / 3]))


def test_gate_refuses_a_model_that_forgets_the_original_classes():
    base = small_model(7)
    val = random_windows(40, ALL_CLASSES, seed=3)
    # Ground truth: the base model's own answers on original-class clips (base scores 100% there).
    p_base = window_probabilities(base, ORIGINAL_CLASSES, val, ALL_CLASSES)
    ids, pred = clip_predictions(p_base, val.clip)
    is_new = np.isin(np.arange(len(ids)), np.arange(0, len(ids), 4))  # every 4th clip performs a new class
    truth = np.where(is_new, ALL_CLASSES.index("salute"), pred)
    lut = {c: t for c, t in zip(ids.tolist(), truth.tolist())}
    val = WindowDataset(val.body, val.hands, val.face, np.array([lut[c] for c in val.clip]), val.subject, val.clip,
                        ALL_CLASSES)
    m_base = clip_metrics(window_probabilities(base, ORIGINAL_CLASSES, val, ALL_CLASSES), val)
    assert m_base.original_accuracy == 1.0 and m_base.new_accuracy == 0.0

    # Candidate that forgets: it answers "salute" for everything (new classes perfect, originals gone).
    forgetful = expand_classifier(base, ORIGINAL_CLASSES, ALL_CLASSES)
    with torch.no_grad():
        forgetful.fused_head.bias[ALL_CLASSES.index("salute")] = 1e3
    m_forget = clip_metrics(window_probabilities(forgetful, ALL_CLASSES, val, ALL_CLASSES), val)
    assert m_forget.new_accuracy == 1.0 and m_forget.original_accuracy == 0.0
    result = gate(m_base, m_forget)
    assert not result.passed and "original-class accuracy dropped 100.0 points" in result.reasons[0]

    # The plain expansion keeps the originals but learns nothing new: refused too.
    same = expand_classifier(base, ORIGINAL_CLASSES, ALL_CLASSES)
    m_same = clip_metrics(window_probabilities(same, ALL_CLASSES, val, ALL_CLASSES), val)
    assert m_same.original_accuracy == 1.0
    refused = gate(m_base, m_same)
    assert not refused.passed and refused.reasons == ("new-class accuracy did not improve (0.0 -> 0.0)",)
    assert refused.to_dict()["candidate"]["original_accuracy"] == 1.0


def test_gate_tolerance_is_one_point_by_default():
    mk = lambda o, n: ClipMetrics(100, 0.0, 0.0, o, n)  # noqa: E731
    assert gate(mk(0.985, 0.0), mk(0.975, 0.6)).passed          # -1.0 point: allowed
    assert not gate(mk(0.985, 0.0), mk(0.970, 0.6)).passed      # -1.5 points: refused
    assert not gate(mk(0.985, 0.0), mk(0.99, float("nan"))).passed


# --- the whole step, with sg.recognition.train's real loop (tiny data, few epochs) ---------------------------

from sg.adaptation.adapt import AdaptConfig, adapt, main, split_by_clip  # noqa: E402
from sg.recognition.bench import synthetic_dataset  # noqa: E402
from sg.recognition.checkpoint import read_metadata  # noqa: E402


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """(base 7-class checkpoint, rehearsal, pseudo, validation) from the constructed gesture dataset."""
    from sg.recognition.train import TrainConfig, train

    root = tmp_path_factory.mktemp("adapt")
    full = synthetic_dataset(num_classes=10, subjects=2, clips_per_class=2, frames=24, seed=0, classes=ALL_CLASSES)
    orig = np.isin(full.label, [ALL_CLASSES.index(c) for c in ORIGINAL_CLASSES])
    rehearsal = remap_labels(full.subset(orig & (full.subject == "s00")), ORIGINAL_CLASSES)
    pseudo = full.subset(~orig & (full.subject == "s00"))
    val = full.subset(full.subject == "s01")
    base = train(full.subset(orig), TrainConfig(epochs=1, model=ModelConfig.small(), classes=ORIGINAL_CLASSES,
                                                warmup_epochs=0), root / "base", progress=False)
    return root, base, rehearsal, pseudo, val


def test_adapt_writes_the_checkpoint_with_the_gate_figures_when_the_gate_passes(tiny):
    root, base, rehearsal, pseudo, val = tiny
    cfg = AdaptConfig(epochs=1, freeze_backbone_epochs=1, max_original_drop=1.0, min_new_gain=-1.0)  # always passes
    result = adapt(base, rehearsal, pseudo, root / "pass.safetensors", validation=val, config=cfg, progress=False,
                   command="python -m sg.adaptation.adapt test")
    assert result.gate.passed and result.checkpoint == root / "pass.safetensors"
    assert result.classes == ALL_CLASSES  # base classes, then the pseudo set's others
    meta = read_metadata(result.checkpoint)
    assert meta["classes"] == list(ALL_CLASSES)
    gate_meta = meta["adaptation"]["gate"]
    assert gate_meta["passed"] and gate_meta["base"]["clips"] == len(set(val.clip.tolist()))
    assert gate_meta["candidate"]["original_accuracy"] == result.gate.candidate.original_accuracy
    assert meta["adaptation"]["added_classes"] == ["handshake", "salute", "thumbs_up"]
    assert meta["adaptation"]["command"] == "python -m sg.adaptation.adapt test"
    assert meta["train_config"]["lr"] == 0.005 and meta["train_config"]["freeze_backbone_epochs"] == 1


def test_adapt_writes_nothing_when_the_gate_refuses(tiny):
    root, base, rehearsal, pseudo, val = tiny
    cfg = AdaptConfig(epochs=1, freeze_backbone_epochs=0, max_original_drop=0.0, min_new_gain=1.0)  # cannot pass
    result = adapt(base, rehearsal, pseudo, root / "refused.safetensors", validation=val, config=cfg, progress=False)
    assert not result.gate.passed and result.checkpoint is None
    assert not (root / "refused.safetensors").exists()


def test_cli_exit_codes_and_report(tiny, tmp_path, capsys):
    root, base, rehearsal, pseudo, val = tiny
    rehearsal.save(tmp_path / "r.npz")
    pseudo.save(tmp_path / "p.npz")
    args = ["--base", str(base), "--rehearsal", str(tmp_path / "r.npz"), "--pseudo", str(tmp_path / "p.npz"),
            "--epochs", "1", "--freeze-epochs", "0", "--no-progress", "--threads", "1"]
    code = main(args + ["--out", str(tmp_path / "x.safetensors"), "--min-new-gain", "100", "--report",
                        str(tmp_path / "gate.json")])
    assert code == 1 and not (tmp_path / "x.safetensors").exists()
    out = capsys.readouterr().out
    assert "REFUSED" in out and "not written" in out
    import json
    report = json.loads((tmp_path / "gate.json").read_text())
    assert report["checkpoint"] is None and report["gate"]["passed"] is False
    assert main(args + ["--out", str(tmp_path / "y.safetensors"), "--pseudo", str(tmp_path / "missing.npz")]) == 2
    assert "--pseudo" in capsys.readouterr().err


def test_split_by_clip_keeps_clips_whole():
    data = random_windows(40, ALL_CLASSES, seed=5, per_clip=4)
    train_part, held = split_by_clip(data, 0.25, seed=0)
    assert len(train_part) + len(held) == 40
    assert not set(train_part.clip.tolist()) & set(held.clip.tolist())


def test_adapt_refuses_early_when_no_added_class_was_verified(tiny):
    root, base, rehearsal, pseudo, val = tiny
    only_old = remap_labels(rehearsal, ALL_CLASSES)  # "pseudo" clips, but all of original classes
    with pytest.raises(AdaptationError, match="no window of the added classes"):
        adapt(base, rehearsal, only_old, root / "none.safetensors", validation=val, progress=False)


def test_rehearsal_memory_is_balanced_whole_clips_and_seeded():
    from sg.adaptation.adapt import rehearsal_memory

    data = random_windows(200, ORIGINAL_CLASSES, seed=3, per_clip=4)
    memory = rehearsal_memory(data, 3, seed=0)
    clips_per_class = {k: len(set(memory.clip[memory.label == k].tolist())) for k in set(memory.label.tolist())}
    assert all(n == 3 for n in clips_per_class.values()) and len(clips_per_class) == len(set(data.label.tolist()))
    for c in set(memory.clip.tolist()):  # a clip comes with all its windows
        assert np.sum(memory.clip == c) == np.sum(data.clip == c)
    assert rehearsal_memory(data, 3, seed=0).sha256() == memory.sha256()
    assert rehearsal_memory(data, 3, seed=1).sha256() != memory.sha256()


def test_adapt_refuses_a_rehearsal_set_with_human_labels_of_the_new_classes(tiny):
    root, base, rehearsal, pseudo, val = tiny
    leaky = WindowDataset.concat([remap_labels(rehearsal, ALL_CLASSES), pseudo])
    with pytest.raises(AdaptationError, match="rehearsal: field label holds windows of"):
        adapt(base, leaky, pseudo, root / "leak.safetensors", validation=val, progress=False)
    assert not (root / "leak.safetensors").exists()


def test_the_gate_validates_original_classes_on_subjects_the_base_never_trained_on():
    from sg.adaptation.adapt import hold_out_unseen_subjects

    data = random_windows(60, ORIGINAL_CLASSES, seed=4, per_clip=3)
    subjects = np.array(["lab01", "lab02", "lab09"])[np.arange(60) // 3 % 3]
    data = WindowDataset(data.body, data.hands, data.face, data.label, subjects, data.clip, data.classes)
    train_part, held, rule = hold_out_unseen_subjects(data, {"val_subjects": ["lab09", "lab10"]}, 0.2, seed=0)
    assert set(held.subject.tolist()) == {"lab09"} and "lab09" not in set(train_part.subject.tolist())
    assert len(train_part) + len(held) == 60 and "never trained on" in rule
    # No unseen subject in the rehearsal: a clip hold-out, and the rule says so.
    train_part, held, rule = hold_out_unseen_subjects(data, {"val_subjects": ["lab10"]}, 0.2, seed=0)
    assert not set(train_part.clip.tolist()) & set(held.clip.tolist()) and "rehearsal clips" in rule
    with pytest.raises(AdaptationError, match="nothing is left to rehearse"):
        hold_out_unseen_subjects(data, {"val_subjects": ["lab01", "lab02", "lab09"]}, 0.2, seed=0)
