"""``tgsformer run``: the offline pipeline from a bag (frames, scoring, missing topics)."""

from pathlib import Path

import pytest
import torch


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    from bags.convert import convert_sequence
    from tgsformer_core.data.synthetic import generate_dataset

    root = tmp_path_factory.mktemp("runbag")
    generate_dataset(root / "d", 0, 1, frames_per_scene=3, image_hw=(120, 160), seed=5, workers=1, progress=False)
    pkl = sorted((root / "d" / "scene_occ" / "global_occ_package").glob("*.pkl"))[0]
    convert_sequence(pkl, root / "bag", fps=5.0, progress=False)
    return root / "bag"


@pytest.fixture(scope="module")
def pipeline():
    from tgsformer_core.models.config import load_preset
    from tgsformer_core.models.tgsformer import TGSFormer
    from tgsformer_core.runtime.pipeline import MappingPipeline

    torch.manual_seed(0)
    return MappingPipeline(TGSFormer(load_preset("tiny")).eval())


def test_run_processes_every_frame_and_scores_the_map(bag, pipeline):
    from bags.run import run_bag

    pipeline.reset()
    rep = run_bag(bag, pipeline=pipeline, progress=False, keep_occupancy=True)
    assert rep.frames == 3 and not rep.skipped
    assert rep.metrics is not None and 0.0 <= rep.metrics["iou"] <= 1.0
    assert rep.metrics["counts"]["n_voxels"] > 0
    assert rep.memory_primitives[-1] == len(pipeline.memory) > 0
    s = rep.summary()
    assert s["frames"] == 3 and "iou" in s


def test_missing_topic_is_a_clear_error(bag, pipeline):
    from bags.errors import BagError
    from bags.run import run_bag

    with pytest.raises(BagError, match=r"topics \['/no/such/image'\] are missing"):
        run_bag(bag, pipeline=pipeline, progress=False, image_topic="/no/such/image")


def test_summary_keeps_the_old_skip_names_under_skipped_legacy():
    """Scripts written against 0.1's `tgsformer run` JSON (`no_pose`, `bad_image`, ...) still
    find their counts: the node's names in `skipped`, the old ones in `skipped_legacy`."""
    from bags.run import RunReport

    r = RunReport(frames=3, skipped={"dropped_no_pose": 2, "bad_image_data": 1, "skipped_rate": 4})
    s = r.summary()
    assert s["skipped"] == {"dropped_no_pose": 2, "bad_image_data": 1, "skipped_rate": 4}
    assert s["skipped_legacy"] == {"no_pose": 2, "bad_image": 1}
