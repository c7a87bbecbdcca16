"""Paired bootstrap (roigd.evaluation.bootstrap) and `roigd compare`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from roigd.cli.main import main
from roigd.evaluation.bootstrap import METRICS, paired_bootstrap, resampled_metrics
from roigd.evaluation.predictions import Detection, ImagePredictions, ground_truth_predictions, write_predictions
from roigd.evaluation.scoring import judge, score
from roigd.records import Annotation, GraspObject
from tests.evaluation.test_cli_score import vmrd_folder
from tests.evaluation.test_scoring import MemoryDataset

CLASSES = ("mug", "box", "pen")


def random_scenes(rng: np.random.Generator, n: int) -> tuple[MemoryDataset, dict[str, ImagePredictions]]:
    """n scenes of 1-4 objects (some without grasps) and noisy predictions: shifted and turned
    grasps, lost objects, false detections, continuous scores (no ties)."""
    anns, preds = [], {}
    for i in range(n):
        objects, grasps, owner, dets = [], [], [], []
        for k in range(int(rng.integers(1, 5))):
            x = 150.0 * k + rng.uniform(0, 20)
            name = CLASSES[int(rng.integers(len(CLASSES)))]
            objects.append(GraspObject(index=k + 1, name=name, box=np.array([x, 10.0, x + 80.0, 90.0])))
            if rng.random() < 0.8:
                grasps.append([x + 40.0, 50.0, 30.0, 10.0, rng.uniform(-90, 90)])
                owner.append(k)
            if rng.random() < 0.85:
                g = np.array(grasps[-1] if owner and owner[-1] == k else [x + 40.0, 50.0, 30.0, 10.0, 0.0])
                g[:2] += rng.normal(0, 6, 2)
                g[4] += rng.choice([0.0, 50.0])
                label = name if rng.random() < 0.9 else CLASSES[(CLASSES.index(name) + 1) % 3]
                box = [x + rng.normal(0, 8), 10, x + 80, 90]
                dets.append(Detection(label=label, score=float(rng.random()), box=box, grasps=[list(g)],
                                      grasp_scores=[float(rng.uniform(0.3, 1.0))]))
        if rng.random() < 0.5:
            dets.append(Detection(label=CLASSES[0], score=float(rng.random()), box=[500, 200, 560, 260],
                                  grasps=[[530, 230, 30, 10, 0]], grasp_scores=[0.5]))
        image_id = f"s{i}"
        anns.append(Annotation(image_id=image_id, size=(480, 640), objects=tuple(objects),
                               grasps=np.array(grasps, float).reshape(-1, 5), grasp_owner=owner))
        preds[image_id] = ImagePredictions(image_id, dets)
    return MemoryDataset(anns), preds


def duplicated(data: MemoryDataset, preds: dict[str, ImagePredictions],
               counts: np.ndarray) -> tuple[MemoryDataset, dict[str, ImagePredictions]]:
    """The data set with image i written out counts[i] times (new ids), predictions alike."""
    anns, out = [], {}
    for image_id, m in zip(data.ids, counts):
        for copy in range(int(m)):
            new_id = f"{image_id}#{copy}"
            ann = data.load_annotation(image_id)
            anns.append(Annotation(image_id=new_id, size=ann.size, objects=ann.objects, grasps=ann.grasps,
                                   grasp_owner=ann.grasp_owner))
            out[new_id] = ImagePredictions(new_id, preds[image_id].detections)
    return MemoryDataset(anns), out


@pytest.mark.parametrize("seed, rank", [(0, "object"), (1, "object"), (2, "object"), (0, "pair"), (1, "pair")])
def test_a_resample_scores_like_the_images_written_out_that_many_times(seed: int, rank: str) -> None:
    rng = np.random.default_rng(seed)
    data, preds = random_scenes(rng, 12)
    judged = judge(data, preds, rank=rank)
    ones = resampled_metrics(judged, np.ones(12, np.int64))
    plain = score(data, preds, rank=rank)
    for name in METRICS:
        assert ones[name] == pytest.approx(getattr(plain, name))
    counts = rng.integers(0, 4, 12)
    counts[0] = max(counts[0], 1)
    again = score(*duplicated(data, preds, counts), rank=rank)
    resampled = resampled_metrics(judged, counts)
    for name in METRICS:
        assert resampled[name] == pytest.approx(getattr(again, name)), name
    assert 0.0 < plain.map_grasp < plain.map_object < 1.0  # the noise makes the check mean something


def test_a_file_against_itself_differs_by_nothing_and_against_ground_truth_loses() -> None:
    data, preds = random_scenes(np.random.default_rng(3), 20)
    noisy = judge(data, preds)
    same = paired_bootstrap(noisy, noisy, resamples=50)
    assert set(same) == set(METRICS)
    assert all(d.difference == 0 and d.low == 0 and d.high == 0 and d.b_better == 0 for d in same.values())
    truth = judge(data, {i: ground_truth_predictions(data.load_annotation(i), True) for i in data.ids})
    better = paired_bootstrap(noisy, truth, resamples=200, seed=1)
    assert better["map_grasp"].b == 1.0 and better["map_grasp"].a < 1.0
    assert 0 < better["map_grasp"].low <= better["map_grasp"].difference <= better["map_grasp"].high
    assert better["map_grasp"].b_better == 1.0
    assert paired_bootstrap(noisy, truth, resamples=200, seed=1) == better  # deterministic given the seed


def test_ranking_pairs_moves_map_with_grasp_only() -> None:
    data, preds = random_scenes(np.random.default_rng(5), 40)
    by_object, by_pair = score(data, preds), score(data, preds, rank="pair")
    assert by_pair.map_grasp != by_object.map_grasp  # the grasp scores vary, so the order does
    assert by_pair.map_object == by_object.map_object and by_pair.grasp_accuracy == by_object.grasp_accuracy
    assert by_object.to_dict()["map_grasp_rank"] == "object" and by_pair.to_dict()["map_grasp_rank"] == "pair"


def test_grasp_only_files_compare_grasp_accuracy_only() -> None:
    data, preds = random_scenes(np.random.default_rng(4), 10)
    agnostic = {i: ImagePredictions(i, [Detection(label=None, score=d.score, box=None, grasps=d.grasps,
                                                  grasp_scores=d.grasp_scores) for d in p.detections])
                for i, p in preds.items()}
    result = paired_bootstrap(judge(data, agnostic), judge(data, preds), resamples=20)
    assert list(result) == ["grasp_accuracy"]
    assert result["grasp_accuracy"].difference == 0.0  # same top-1 grasps


def compare(capsys: pytest.CaptureFixture, *args: str) -> tuple[int, str, str]:
    code = main(["compare", *args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_cli_compare_json_table_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = vmrd_folder(tmp_path / "vmrd")
    from roigd.data.registry import open_dataset

    dataset = open_dataset(data, "vmrd")
    truth = [ground_truth_predictions(dataset.annotation(i), True) for i in range(len(dataset))]
    write_predictions(tmp_path / "b.json", truth)
    write_predictions(tmp_path / "a.json", truth[:1])  # scenes 2 and 3 not predicted
    args = [str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--data", str(data), "--format", "vmrd"]
    code, out, _ = compare(capsys, *args, "--resamples", "30", "--json")
    assert code == 0 and out.count("\n") == 1
    result = json.loads(out)
    assert result["images"] == 3 and result["resamples"] == 30
    assert result["metrics"]["map_grasp"]["b"] == 1.0 and result["metrics"]["map_grasp"]["a"] < 1.0
    assert set(result["metrics"]["map_grasp"]) == {"a", "b", "difference", "low", "high", "b_better"}
    assert result["map_grasp_rank"] == "object"
    # scenes 2 and 3 have grasps: right in B (the ground truth) only, wrong in A (no prediction)
    assert result["top1_changes"] == {"judged": 3, "a_only": 0, "b_only": 2, "p_value": 0.5}
    assert result["object_changes"]["a_only"] == 0 and result["object_changes"]["b_only"] > 0
    code, out, _ = compare(capsys, *args, "--split", "test", "--resamples", "10")
    assert code == 0 and "2 images, 10 draws" in out and "map_grasp" in out
    assert "right in A only on 0 images, in B only on 2, of 2 judged; sign test p = 0.5" in out
    assert "objects with grasps found with a right top grasp in A only: 0, in B only: " in out
    code, out, _ = compare(capsys, *args, "--resamples", "10", "--rank", "pair", "--json")
    assert code == 0 and json.loads(out)["map_grasp_rank"] == "pair"
    assert json.loads(out)["metrics"]["map_grasp"]["b"] == 1.0
    code, out, err = compare(capsys, *args, "--resamples", "0")
    assert code == 2 and out == "" and "--resamples must be at least 1" in err
    (tmp_path / "c.json").write_text('{"images": [{"image": "99999", "detections": []}]}')
    code, out, err = compare(capsys, str(tmp_path / "a.json"), str(tmp_path / "c.json"), "--data", str(data),
                             "--format", "vmrd")
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "c.json" in err and "image '99999' is not in the vmrd data set" in err


def relabelled(data: MemoryDataset, rng: np.random.Generator) -> MemoryDataset:
    """The same images and objects with other grasp labels: each label kept, turned by 60 degrees
    (no longer matching the predictions) or dropped."""
    anns = []
    for image_id in data.ids:
        ann = data.load_annotation(image_id)
        fate = rng.integers(0, 3, ann.grasps.shape[0])
        grasps = ann.grasps.copy()
        grasps[fate == 1, 4] += 60.0
        keep = fate < 2
        anns.append(Annotation(image_id=image_id, size=ann.size, objects=ann.objects, grasps=grasps[keep],
                               grasp_owner=ann.grasp_owner[keep]))
    return MemoryDataset(anns)


def test_several_labellings_are_averaged_and_drawn_too() -> None:
    rng = np.random.default_rng(5)
    data, preds = random_scenes(rng, 30)
    other = relabelled(data, rng)
    truth = {i: ground_truth_predictions(data.load_annotation(i), True) for i in data.ids}
    a, b = [judge(data, preds), judge(other, preds)], [judge(data, truth), judge(other, truth)]
    one = paired_bootstrap(a[0], b[0], resamples=100, seed=2)
    assert paired_bootstrap(a[:1], b[:1], resamples=100, seed=2) == one  # one labelling: the plain bootstrap
    both = paired_bootstrap(a, b, resamples=100, seed=2)
    second = paired_bootstrap(a[1], b[1], resamples=100, seed=2)
    for name in METRICS:
        assert both[name].a == pytest.approx((one[name].a + second[name].a) / 2), name
        assert both[name].b == pytest.approx((one[name].b + second[name].b) / 2), name
    assert second["map_grasp"].b < one["map_grasp"].b == 1.0  # the other labelling judges differently
    assert both["map_object"].a == pytest.approx(one["map_object"].a)  # boxes are the same
    with pytest.raises(ValueError, match="labellings"):
        paired_bootstrap(a, b[:1], resamples=10)


def test_the_labellings_luck_widens_the_interval() -> None:
    # Ten copies of one scene: drawing images changes nothing. B's grasp is the label of the first
    # labelling, A's the label of the second: B ahead by 1 on the first, behind by 1 on the second.
    mug = (GraspObject(index=1, name="mug", box=np.array([10.0, 10.0, 60.0, 50.0])),)
    first, second = [35.0, 30.0, 30.0, 10.0, 0.0], [35.0, 30.0, 30.0, 10.0, 60.0]
    labellings = [MemoryDataset([Annotation(image_id=f"s{i}", size=(90, 160), objects=mug, grasps=[g],
                                            grasp_owner=[0]) for i in range(10)]) for g in (first, second)]

    def predictions(grasp: list[float]) -> dict[str, ImagePredictions]:
        return {f"s{i}": ImagePredictions(f"s{i}", [Detection(label="mug", score=0.9, box=[10, 10, 60, 50],
                                                              grasps=[grasp], grasp_scores=[0.9])])
                for i in range(10)}

    a = [judge(d, predictions(second)) for d in labellings]
    b = [judge(d, predictions(first)) for d in labellings]
    alone = paired_bootstrap(a[0], b[0], resamples=200)["grasp_accuracy"]
    assert (alone.difference, alone.low, alone.high) == (1.0, 1.0, 1.0)
    both = paired_bootstrap(a, b, resamples=200)["grasp_accuracy"]
    assert (both.a, both.b, both.difference) == (0.5, 0.5, 0.0)
    assert (both.low, both.high) == (-1.0, 1.0) and 0.15 < both.b_better < 0.35  # both picks the first: 1/4


def test_cli_compare_with_other_labellings(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import shutil

    data = vmrd_folder(tmp_path / "vmrd")
    from roigd.data.registry import open_dataset

    dataset = open_dataset(data, "vmrd")
    truth = [ground_truth_predictions(dataset.annotation(i), True) for i in range(len(dataset))]
    write_predictions(tmp_path / "b.json", truth)
    write_predictions(tmp_path / "a.json", truth[:1])
    other = tmp_path / "other"  # the same scenes; the mug of scene 1 labelled with other grasps
    shutil.copytree(data, other)
    (other / "Grasps" / "00001.txt").write_text("0 0 10 0 10 5 0 5 1\n")
    args = [str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--data", str(data), "--format", "vmrd",
            "--split", "test", "--resamples", "20"]
    code, out, _ = compare(capsys, *args, "--labels", str(other), "--json")
    assert code == 0
    result = json.loads(out)
    assert result["labellings"] == 2 and result["images"] == 2
    assert result["metrics"]["grasp_accuracy"]["b"] == pytest.approx(0.75)  # 1 on --data, 1/2 on the other
    code, out, _ = compare(capsys, *args, "--labels", str(other))
    assert code == 0 and "2 images, the mean over 2 labellings, 20 draws" in out
    moved = tmp_path / "moved"  # not the same scenes
    shutil.copytree(data, moved)
    xml = moved / "Annotations" / "00002.xml"
    xml.write_text(xml.read_text().replace("cup", "can"))
    code, out, err = compare(capsys, *args, "--labels", str(moved))
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "moved" in err and "image 00002 has other objects" in err
