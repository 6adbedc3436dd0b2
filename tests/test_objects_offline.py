"""The object layer offline: ``tgsformer objects MAP --json``, ``tgsformer run --objects``, Rerun boxes."""

from __future__ import annotations

import json
from collections import defaultdict

import numpy as np
import pytest
from _objects_fixtures import BOXES, which_box, write_object_map


@pytest.fixture(scope="module")
def object_map(tmp_path_factory):
    return write_object_map(tmp_path_factory.mktemp("objmap") / "map.safetensors")


def test_objects_cli_json(object_map, capsys):
    from tgsformer_ros.cli import main

    assert main(["objects", str(object_map), "--json"]) == 0
    objs = json.loads(capsys.readouterr().out)["objects"]
    assert sorted((which_box(o["centroid_m"]), o["class"]) for o in objs) == sorted((k, v[1]) for k, v in BOXES.items())
    sofa_b = next(o for o in objs if which_box(o["centroid_m"]) == "sofa_b")
    assert sofa_b["size_m"][2] == pytest.approx(0.8, abs=0.17) and 0.5 < sofa_b["mean_probability"] <= 1.0
    assert len({o["id"] for o in objs}) == 3
    assert main(["objects", str(object_map), "--class", "chair"]) == 0
    assert "1 objects" in capsys.readouterr().out
    assert main(["objects", str(object_map), "--class", "floor"]) == 2
    assert main(["objects", str(object_map.parent / "missing.safetensors")]) == 2


def test_rerun_logs_boxes_with_labels_and_ids(object_map, tmp_path):
    import rerun as rr

    from tgsformer_core.runtime.pipeline import MappingPipeline
    from tgsformer_core.viz import RerunVisualizer

    p = MappingPipeline.from_checkpoint()
    p.load_map(object_map)
    objs = p.map_objects()
    path = tmp_path / "objects.rrd"
    with RerunVisualizer(sink="save", path=path, blueprint=False) as v:
        v.log_objects(objs)
    out = defaultdict(list)
    for ch in rr.chunk.RrdReader(path).stream():
        out[ch.entity_path].append(ch.to_record_batch())
    assert "/world/objects" in out
    names = {n for rb in out["/world/objects"] for n in rb.schema.names}
    labels = [x for rb in out["/world/objects"] for col in rb.schema.names if col.endswith("Boxes3D:labels") for x in rb.column(col).to_pylist() if x]
    assert any("Boxes3D:quaternions" in n for n in names)
    flat = sorted(s for row in labels for s in row)
    assert flat == sorted(f"{o.class_name} #{o.id} {o.mean_probability:.2f}" for o in objs)


def test_run_writes_objects_at_the_end(tmp_path):
    from bags.convert import convert_sequence
    from bags.run import main
    from tgsformer_core.data.synthetic import generate_dataset

    generate_dataset(tmp_path / "data", 0, 1, frames_per_scene=3, image_hw=(120, 160), seed=7, workers=1, progress=False)
    pkl = sorted((tmp_path / "data" / "scene_occ" / "global_occ_package").glob("*.pkl"))[0]
    convert_sequence(pkl, tmp_path / "bag", fps=2.0, progress=False)
    out = tmp_path / "objects.json"
    assert main([str(tmp_path / "bag"), "--objects", str(out), "--no-progress", "--save-map", str(tmp_path / "m.safetensors")]) == 0
    objs = json.loads(out.read_text())["objects"]
    assert isinstance(objs, list)
    for o in objs:
        assert o["class"] in ("chair", "bed", "sofa", "table", "tvs", "furniture", "objects") and o["n_voxels"] >= 10
        assert np.isfinite(o["centroid_m"]).all()
    # the same map read back by the CLI gives the same objects
    from tgsformer_core.mapping.objects import objects_json
    from tgsformer_core.runtime.pipeline import MappingPipeline

    p = MappingPipeline.from_checkpoint()
    p.load_map(tmp_path / "m.safetensors")
    assert json.loads(objects_json(p.map_objects()))["objects"] == objs
