"""Metrics: AP by hand, VOC matching, mAP with grasp rules, rectangle-metric edges."""

from __future__ import annotations

import numpy as np
import pytest

from roigd.evaluation.metrics import (
    RANKINGS,
    Detections,
    GroundTruth,
    accuracy,
    average_precision,
    evaluate_detections,
    grouped_rectangle_metric,
    judge_detections,
    match_detections,
    top1_correct,
)
from roigd.geometry import box_iou, paired_box_iou, paired_rotated_iou, rectangle_metric, rotated_iou

GT_GRASP = np.array([100.0, 100.0, 40.0, 20.0, 0.0])
MUG, CUP, BOWL, KNIFE = 0, 1, 2, 3


# -- rectangle metric ------------------------------------------------------------

@pytest.mark.parametrize("theta, expected", [(29.0, True), (-29.0, True), (31.0, False), (-31.0, False)])
def test_angle_29_right_31_wrong(theta: float, expected: bool) -> None:
    pred = GT_GRASP.copy()
    pred[4] = theta
    assert top1_correct(pred, GT_GRASP[None]) is expected


@pytest.mark.parametrize("dx, expected", [(23.9, True), (24.1, False)])
def test_iou_just_above_and_below_quarter(dx: float, expected: bool) -> None:
    # Same angle, shifted along w: IoU = (40 - dx) / (40 + dx), 0.25 at dx = 24.
    pred = GT_GRASP + np.array([dx, 0.0, 0.0, 0.0, 0.0])
    assert top1_correct(pred, GT_GRASP[None]) is expected


@pytest.mark.parametrize("pred_theta, gt_theta", [(180.0, 0.0), (170.0, -10.0), (-89.0, 89.0), (-190.0, -10.0)])
def test_theta_plus_180_is_the_same_grasp(pred_theta: float, gt_theta: float) -> None:
    gt = GT_GRASP.copy()
    gt[4] = gt_theta
    pred = GT_GRASP.copy()
    pred[4] = pred_theta
    assert top1_correct(pred, gt[None])


def test_top1_none_or_no_truth_is_wrong() -> None:
    assert not top1_correct(None, GT_GRASP[None])
    assert not top1_correct(GT_GRASP, np.zeros((0, 5)))


def test_accuracy() -> None:
    assert accuracy([True, False, True, True]) == 0.75
    assert np.isnan(accuracy([]))


# -- average precision -----------------------------------------------------------

def test_ap_three_detections_by_hand() -> None:
    # Ranked TP, FP, TP with 2 objects: precision 1, 1/2, 2/3 at recall 1/2, 1/2, 1.
    # Envelope: 1 up to recall 1/2, 2/3 up to 1 -> AP = 1/2 + 1/2 * 2/3 = 5/6.
    assert average_precision([0.9, 0.8, 0.7], [True, False, True], 2) == pytest.approx(5 / 6)


def test_ap_envelope_and_missed_ground_truth() -> None:
    # FP, TP, TP with 3 objects: recall reaches 2/3 only; precision envelope 2/3 -> AP = 2/3 * 2/3.
    assert average_precision([0.9, 0.8, 0.7], [False, True, True], 3) == pytest.approx(4 / 9)


def test_ap_ranks_by_score_not_input_order() -> None:
    assert average_precision([0.7, 0.9, 0.8], [True, True, False], 2) == pytest.approx(5 / 6)


def test_ap_edge_cases() -> None:
    assert average_precision([0.5], [True], 1) == 1.0
    assert average_precision([], [], 4) == 0.0
    assert average_precision([0.5, 0.4], [False, False], 1) == 0.0
    assert np.isnan(average_precision([0.5], [False], 0))
    with pytest.raises(ValueError):
        average_precision([0.5, 0.4], [True, True], 1)
    with pytest.raises(ValueError):
        average_precision([0.5], [True, False], 2)


def test_ap_equal_scores_keep_input_order() -> None:
    assert average_precision([0.5, 0.5], [True, False], 1) == 1.0
    assert average_precision([0.5, 0.5], [False, True], 1) == 0.5


# -- matching and mAP ------------------------------------------------------------

def box(x: float, y: float, size: float = 50.0) -> list[float]:
    return [x, y, x + size, y + size]


def grasp_at(b: list[float], theta: float = 0.0) -> list[float]:
    return [(b[0] + b[2]) / 2, (b[1] + b[3]) / 2, 30.0, 10.0, theta]


def truth(objects: list[tuple[int, list[float], bool]]) -> GroundTruth:
    """One image's objects (class, box, has a grasp); each graspable object gets one grasp at its centre."""
    grasps = [grasp_at(b) for _, b, g in objects if g]
    owner = [i for i, (_, _, g) in enumerate(objects) if g]
    return GroundTruth(boxes=[b for _, b, _ in objects], labels=[c for c, _, _ in objects],
                       grasps=np.array(grasps).reshape(-1, 5), grasp_owner=owner)


def dets(items: list[tuple[int, float, list[float], bool]]) -> Detections:
    """One image's detections (class, score, box, grasp right?): a wrong grasp is turned by 90 degrees."""
    return Detections(boxes=[b for _, _, b, _ in items], labels=[c for c, _, _, _ in items],
                      scores=[s for _, s, _, _ in items],
                      top_grasps=np.array([grasp_at(b, 0.0 if ok else 90.0) for _, _, b, ok in items]).reshape(-1, 5))


def stack(images: list[tuple[Detections, GroundTruth]]) -> tuple[Detections, GroundTruth]:
    """Several one-image (detections, truth) pairs as one data set."""
    d_list, t_list = zip(*images)
    first_row = np.cumsum([0] + [t.boxes.shape[0] for t in t_list])
    d = Detections(boxes=np.concatenate([x.boxes for x in d_list]), labels=np.concatenate([x.labels for x in d_list]),
                   scores=np.concatenate([x.scores for x in d_list]),
                   top_grasps=np.concatenate([x.top_grasps for x in d_list]),
                   image=np.concatenate([np.full(x.boxes.shape[0], i) for i, x in enumerate(d_list)]))
    t = GroundTruth(boxes=np.concatenate([x.boxes for x in t_list]), labels=np.concatenate([x.labels for x in t_list]),
                    grasps=np.concatenate([x.grasps for x in t_list]),
                    grasp_owner=np.concatenate([x.grasp_owner + first_row[i] for i, x in enumerate(t_list)]),
                    image=np.concatenate([np.full(x.boxes.shape[0], i) for i, x in enumerate(t_list)]))
    return d, t


def test_match_takes_highest_iou_and_duplicates_are_not_first() -> None:
    t = truth([(MUG, box(0, 0), True), (MUG, box(30, 0), True)])
    d = dets([(MUG, 0.5, box(2, 0), True), (MUG, 0.9, box(1, 0), True), (MUG, 0.7, box(29, 0), True)])
    m = match_detections(d, t)
    assert m.gt_index.tolist() == [0, 0, 1]
    assert m.first.tolist() == [False, True, True]


def test_match_needs_same_class_and_iou_above_half() -> None:
    t = truth([(MUG, box(0, 0), True)])
    # box(0,0,50) vs box(0, y) of height 50: IoU = (50 - y) / (50 + y); exactly 0.5 at y = 50/3.
    d = dets([(CUP, 0.9, box(0, 0), True), (MUG, 0.8, box(0, 50 / 3), True), (MUG, 0.7, box(0, 16), True)])
    m = match_detections(d, t)
    assert m.gt_index.tolist() == [-1, -1, 0]
    assert m.first.tolist() == [False, False, True]


def test_duplicates_are_false_positives() -> None:
    # Two images of one mug each; image A has a duplicate ranked between the two true positives.
    a = (dets([(MUG, 0.9, box(0, 0), True), (MUG, 0.8, box(1, 1), True)]), truth([(MUG, box(0, 0), True)]))
    b = (dets([(MUG, 0.7, box(0, 0), True)]), truth([(MUG, box(0, 0), True)]))
    result = evaluate_detections(*stack([a, b]), n_classes=1)
    assert result.ap[MUG] == pytest.approx(5 / 6)
    assert result.ap_grasp[MUG] == pytest.approx(5 / 6)


def test_wrong_grasp_keeps_its_object_and_duplicate_with_right_grasp_is_fp() -> None:
    image = (dets([(MUG, 0.9, box(0, 0), False), (MUG, 0.8, box(1, 1), True)]), truth([(MUG, box(0, 0), True)]))
    result = evaluate_detections(*image, n_classes=1)
    assert result.ap[MUG] == 1.0
    assert result.ap_grasp[MUG] == 0.0


def test_all_ground_truth_counts_and_undetected_class_is_zero() -> None:
    a = (dets([(MUG, 0.9, box(0, 0), True), (CUP, 0.8, box(100, 0), True)]),
         truth([(MUG, box(0, 0), True), (CUP, box(100, 0), True)]))
    b = (dets([]), truth([(CUP, box(0, 0), True), (BOWL, box(100, 100), True)]))
    result = evaluate_detections(*stack([a, b]), n_classes=3)
    assert result.n_gt.tolist() == [1, 2, 1]
    assert result.ap.tolist() == [1.0, 0.5, 0.0]
    assert result.map_object == pytest.approx(0.5)
    assert result.map_grasp == pytest.approx(0.5)


def test_object_without_grasps_is_left_out_of_map_with_grasp_only() -> None:
    t = truth([(MUG, box(0, 0), False), (MUG, box(100, 0), True), (BOWL, box(0, 100), False)])
    d = dets([(MUG, 0.9, box(0, 0), False), (MUG, 0.85, box(1, 0), True), (MUG, 0.8, box(100, 0), True),
              (BOWL, 0.7, box(0, 100), True)])
    judged = judge_detections(d, t)
    assert judged.grasp_counted.tolist() == [False, False, True, False]
    assert judged.object_tp.tolist() == [True, False, True, True]
    result = evaluate_detections(d, t, n_classes=3)
    assert result.n_gt_grasp.tolist() == [1, 0, 0]
    assert result.ap_grasp[MUG] == 1.0  # the two detections on the no-grasp mug count neither way
    assert np.isnan(result.ap_grasp[BOWL])
    assert result.map_grasp == 1.0
    # Object AP: mug TP, duplicate FP, TP with 2 objects -> 5/6; bowl 1.
    assert result.ap[MUG] == pytest.approx(5 / 6)
    assert result.map_object == pytest.approx((5 / 6 + 1.0) / 2)


def test_detection_of_a_class_without_ground_truth_is_not_averaged() -> None:
    t = truth([(MUG, box(0, 0), True)])
    d = dets([(KNIFE, 0.99, box(0, 0), True), (MUG, 0.5, box(0, 0), True)])
    result = evaluate_detections(d, t, n_classes=4)
    assert np.isnan(result.ap[KNIFE]) and np.isnan(result.ap_grasp[KNIFE])
    assert result.map_object == 1.0 and result.map_grasp == 1.0


def test_detection_without_grasp_is_a_grasp_false_positive() -> None:
    t = truth([(MUG, box(0, 0), True)])
    d = Detections(boxes=[box(0, 0)], labels=[MUG], scores=[0.9], top_grasps=np.full((1, 5), np.nan))
    result = evaluate_detections(d, t, n_classes=1)
    assert result.ap[MUG] == 1.0 and result.ap_grasp[MUG] == 0.0


def test_grasp_judged_against_own_object_only() -> None:
    # Two touching mugs: the detection of mug 0 carries a grasp that is right for mug 1 only.
    t = truth([(MUG, box(0, 0), True), (MUG, box(40, 0), True)])
    wrong_owner = np.array([grasp_at(box(40, 0))] * 3)
    ok = grouped_rectangle_metric(wrong_owner, np.array([0, 1, -1]), t.grasps, t.grasp_owner)
    assert ok.tolist() == [False, True, False]


def test_ground_truth_as_detections_scores_one() -> None:
    rng = np.random.default_rng(0)
    images = []
    for _ in range(5):
        objs = [(int(rng.integers(0, 3)), box(float(x), float(y)), True)
                for x, y in rng.uniform(0, 500, size=(4, 2))]
        t = truth(objs)
        d = dets([(c, float(rng.uniform()), b, True) for c, b, _ in objs])
        images.append((d, t))
    result = evaluate_detections(*stack(images), n_classes=3)
    assert result.map_object == 1.0 and result.map_grasp == 1.0


def test_no_images_and_bad_labels() -> None:
    result = evaluate_detections(dets([]), truth([]), n_classes=2)
    assert np.isnan(result.map_object) and np.isnan(result.map_grasp)
    with pytest.raises(ValueError):
        evaluate_detections(dets([]), truth([(5, box(0, 0), True)]), n_classes=2)


def random_scene_grasps(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(0, 200, n), rng.uniform(0, 150, n), rng.uniform(10, 60, n),
                            rng.uniform(5, 30, n), rng.uniform(-90, 90, n)])


def test_grouped_rectangle_metric_equals_per_group_rectangle_metric() -> None:
    rng = np.random.default_rng(1)
    n_groups = 40
    truth_g = random_scene_grasps(rng, 400)
    truth_group = rng.integers(0, n_groups, 400)
    source = rng.integers(0, 400, 150)
    pred = np.concatenate([truth_g[source] + rng.normal(0, 1, (150, 5)) * [4, 4, 3, 2, 12],
                           random_scene_grasps(rng, 50), np.full((5, 5), np.nan)])
    own_group = np.where(rng.uniform(size=150) < 0.8, truth_group[source], rng.integers(-1, n_groups + 3, 150))
    pred_group = np.concatenate([own_group, rng.integers(-1, n_groups + 3, 50), np.zeros(5, dtype=int)])
    got = grouped_rectangle_metric(pred, pred_group, truth_g, truth_group)
    expected = [g >= 0 and np.all(np.isfinite(p)) and bool(rectangle_metric(p, truth_g[truth_group == g])[0])
                for p, g in zip(pred, pred_group)]
    assert got.tolist() == expected
    assert 20 < got.sum() < 180


def test_grasp_of_another_image_does_not_count() -> None:
    truth_g = np.array([GT_GRASP, GT_GRASP + [300, 0, 0, 0, 0]])
    assert grouped_rectangle_metric(truth_g, [1, 0], truth_g, [0, 1]).tolist() == [False, False]
    assert grouped_rectangle_metric(truth_g, [0, 1], truth_g, [0, 1]).tolist() == [True, True]


def test_matching_many_images_equals_matching_each_image() -> None:
    rng = np.random.default_rng(2)
    images = []
    for _ in range(300):
        objs = [(int(rng.integers(0, 3)), box(float(x), float(y)), bool(rng.uniform() > 0.2))
                for x, y in rng.uniform(0, 200, size=(int(rng.integers(0, 6)), 2))]
        picks = [objs[k] for k in rng.integers(0, len(objs), 4)] if objs else []
        items = [(c, float(rng.uniform()), list(np.array(b) + rng.normal(0, 8, 4)), bool(rng.uniform() > 0.3))
                 for c, b, _ in picks]
        images.append((dets(items), truth(objs)))
    d, t = stack(images)
    judged = judge_detections(d, t)
    one_by_one = [judge_detections(*image) for image in images]
    for name in ("object_tp", "grasp_tp", "grasp_counted"):
        assert getattr(judged, name).tolist() == np.concatenate([getattr(j, name) for j in one_by_one]).tolist()
    assert 0 < judged.grasp_tp.sum() < judged.object_tp.sum() < d.boxes.shape[0]


def test_paired_ious_are_the_diagonals() -> None:
    rng = np.random.default_rng(3)
    ga = np.column_stack([rng.uniform(0, 50, (40, 2)), rng.uniform(5, 30, (40, 2)), rng.uniform(-90, 90, 40)])
    gb = ga + np.column_stack([rng.normal(0, 5, (40, 2)), np.zeros((40, 2)), rng.normal(0, 20, 40)])
    np.testing.assert_allclose(paired_rotated_iou(ga, gb), np.diag(rotated_iou(ga, gb)), atol=1e-12)


def test_paired_box_iou_is_the_diagonal_of_box_iou() -> None:
    rng = np.random.default_rng(3)
    corner = rng.uniform(0, 100, (50, 2, 2))
    a = np.concatenate([corner[:, 0], corner[:, 0] + rng.uniform(0, 60, (50, 2))], axis=1)
    b = np.concatenate([corner[:, 1], corner[:, 1] + rng.uniform(0, 60, (50, 2))], axis=1)
    a[0, 2:] = a[0, :2]  # an empty box
    np.testing.assert_allclose(paired_box_iou(a, b), np.diag(box_iou(a, b)), atol=1e-12)


def test_found_grasp_accuracy_counts_found_graspable_objects_only() -> None:
    t = truth([(MUG, box(0, 0), True), (MUG, box(100, 0), True), (CUP, box(0, 100), True),
               (BOWL, box(100, 100), False), (CUP, box(200, 200), True)])
    d = dets([(MUG, 0.9, box(0, 0), True),      # found, right grasp
              (MUG, 0.8, box(1, 0), True),      # duplicate: not a found object
              (MUG, 0.7, box(100, 0), False),   # found, wrong grasp
              (CUP, 0.6, box(0, 100), False),   # found, wrong grasp
              (BOWL, 0.5, box(100, 100), True),  # found, but the bowl has no grasp
              (CUP, 0.4, box(300, 300), True)])  # false positive; the last cup is missed
    result = evaluate_detections(d, t, n_classes=3)
    assert result.n_found == 3
    assert result.found_grasp_accuracy == pytest.approx(1 / 3)
    assert result.n_found_class[[MUG, CUP, BOWL]].tolist() == [2, 1, 0]
    assert result.n_found_right[[MUG, CUP, BOWL]].tolist() == [1, 0, 0]
    assert np.isnan(evaluate_detections(dets([]), t, n_classes=3).found_grasp_accuracy)


# -- ranking pairs ---------------------------------------------------------------

def with_grasp_scores(d: Detections, grasp_scores: list[float]) -> Detections:
    return Detections(boxes=d.boxes, labels=d.labels, scores=d.scores, top_grasps=d.top_grasps, image=d.image,
                      top_grasp_scores=grasp_scores)


def test_pair_ranking_puts_a_likely_wrong_grasp_last_and_leaves_object_map() -> None:
    t = truth([(MUG, box(0, 0), True), (MUG, box(100, 0), True)])
    d = with_grasp_scores(dets([(MUG, 0.9, box(0, 0), False), (MUG, 0.8, box(100, 0), True)]), [0.2, 0.9])
    by_object = evaluate_detections(d, t, n_classes=1)
    by_pair = evaluate_detections(d, t, n_classes=1, rank="pair")
    # Object order FP, TP: precision 1/2 at recall 1/2 -> 1/4. Pair order (0.72, 0.18) TP, FP: 1/2.
    assert by_object.map_grasp == pytest.approx(0.25)
    assert by_pair.map_grasp == pytest.approx(0.5)
    assert by_object.map_object == by_pair.map_object == 1.0
    assert by_object.found_grasp_accuracy == by_pair.found_grasp_accuracy == 0.5


def test_pair_ranking_lets_the_duplicate_with_the_surer_grasp_take_the_object() -> None:
    t = truth([(MUG, box(0, 0), True)])
    d = with_grasp_scores(dets([(MUG, 0.9, box(0, 0), False), (MUG, 0.8, box(1, 0), True)]), [0.1, 0.9])
    by_object = judge_detections(d, t)
    by_pair = judge_detections(d, t, rank="pair")
    assert by_object.object_tp.tolist() == by_pair.object_tp.tolist() == [True, False]
    assert by_object.grasp_tp.tolist() == [False, False] and by_pair.grasp_tp.tolist() == [False, True]
    assert by_pair.grasp_first.tolist() == [False, True]
    np.testing.assert_allclose(by_pair.grasp_scores, [0.09, 0.72])
    assert evaluate_detections(d, t, n_classes=1).map_grasp == 0.0
    result = evaluate_detections(d, t, n_classes=1, rank="pair")
    assert result.map_grasp == 1.0 and result.map_object == 1.0 and result.found_grasp_accuracy == 1.0


def test_without_grasp_scores_both_rankings_agree_and_a_bad_ranking_is_refused() -> None:
    t = truth([(MUG, box(0, 0), True), (MUG, box(100, 0), True), (CUP, box(0, 100), True)])
    d = dets([(MUG, 0.9, box(0, 0), False), (MUG, 0.8, box(100, 0), True), (CUP, 0.7, box(0, 100), True),
              (CUP, 0.6, box(1, 100), True)])
    results = [evaluate_detections(d, t, n_classes=2, rank=rank) for rank in RANKINGS]
    np.testing.assert_array_equal(results[0].ap_grasp, results[1].ap_grasp)
    assert results[0].map_grasp == results[1].map_grasp == pytest.approx((0.25 + 1.0) / 2)
    assert results[0].found_grasp_accuracy == results[1].found_grasp_accuracy == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="rank must be one of object, pair"):
        d.ranking_scores("grasp")
    with pytest.raises(ValueError, match="top_grasp_scores"):
        with_grasp_scores(d, [0.5])
