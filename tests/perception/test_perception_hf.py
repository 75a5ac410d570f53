"""hf: depth and mask-generation models, tiny and random, built here and loaded through the
same hf:<folder> specs users give; the per-frame cache; `agrivln data depth`."""

from __future__ import annotations

import io
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("torch")
pytest.importorskip("transformers")

sys.path.insert(0, str(Path(__file__).parent))

from tiny_perception import build_tiny_depth, build_tiny_depth_pro, build_tiny_sam
from typer.testing import CliRunner

from agrivln.cli import app
from agrivln.models import encode_image_jpeg
from agrivln.perception import (
    PerceptionCache,
    load_depth_estimator,
    load_segmenter,
    precompute_depth,
)
from agrivln.perception._cache import CachedDepthEstimator
from agrivln.perception._hf import HFDepthEstimator


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny_perception")
    return {
        "depth": build_tiny_depth(root / "depth"),
        "metric": build_tiny_depth(root / "metric", metric=True),
        "sam": build_tiny_sam(root / "sam"),
        "depth_pro": build_tiny_depth_pro(root / "depth_pro"),
    }


def _frame(seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    return encode_image_jpeg(rng.integers(0, 255, (90, 160, 3), dtype=np.uint8), 160)


def test_hf_depth_loads_and_runs(tiny, tmp_path):
    """A relative model gives 0..1 (near to far) at the frame's size; a metric one says metric."""
    depth = load_depth_estimator(f"hf:{tiny['depth']}", cache_path=tmp_path / "p.sqlite")
    out = depth.estimate(_frame())
    assert out.kind == "relative" and out.size == (160, 90)
    assert out.values.dtype == np.float32
    assert out.values.min() == pytest.approx(0.0) and out.values.max() == pytest.approx(1.0)
    metric = load_depth_estimator(f"hf:{tiny['metric']}", cache=False).estimate(_frame())
    assert metric.kind == "metric" and metric.size == (160, 90)


def test_depth_pro_gives_metres_without_its_transformers_processor(tiny, tmp_path):
    """Depth Pro (MDE's default) loads from an hf:<folder> with no processor files and no
    torchvision: metric depth at the frame's size, positive and finite, equal to the inverse of
    its predicted inverse depth scaled by the focal length of the field of view it estimates
    (transformers' Depth Pro post-processing, restated here from the model's raw outputs)."""
    import torch
    from transformers import DepthProForDepthEstimation

    spec = f"hf:{tiny['depth_pro']}"
    out = load_depth_estimator(spec, cache=False).estimate(_frame(3))
    assert out.kind == "metric" and out.size == (160, 90) and out.values.dtype == np.float32
    assert np.isfinite(out.values).all() and (out.values > 0).all()
    # The same numbers from the model's raw outputs, by the rule the docstring states.
    model = DepthProForDepthEstimation.from_pretrained(tiny["depth_pro"]).eval()
    image = Image.open(io.BytesIO(_frame(3))).convert("RGB")
    rgb = torch.from_numpy(np.asarray(image, dtype=np.float32).copy()).permute(2, 0, 1)
    pixels = torch.nn.functional.interpolate(
        ((rgb / 255 - 0.5) / 0.5)[None], size=(128, 128), mode="bilinear", align_corners=False
    )
    with torch.no_grad():
        raw = model(pixel_values=pixels)
    focal = 0.5 * 160 / np.tan(0.5 * np.deg2rad(float(raw.field_of_view[0])))
    inverse = torch.nn.functional.interpolate(
        raw.predicted_depth[None] * 160 / focal, size=(90, 160), mode="bilinear"
    )[0, 0]
    expected = 1 / np.clip(inverse.numpy(), 1e-4, 1e4)
    assert np.allclose(out.values, expected, rtol=1e-4)


def test_depth_pro_without_a_field_of_view_head_is_refused(tmp_path):
    """A Depth Pro checkpoint without its field-of-view head has no metric scale: one sentence
    says so and names the checkpoint to use."""
    from agrivln.perception import PerceptionError

    folder = build_tiny_depth_pro(tmp_path / "no_fov", fov=False)
    with pytest.raises(PerceptionError, match=r"no field-of-view head.*hf:apple/DepthPro-hf"):
        load_depth_estimator(f"hf:{folder}", cache=False).estimate(_frame(4))


def test_depth_pro_matches_transformers_processor_where_torchvision_exists(tiny):
    """Where torchvision is installed, agrivln's Depth Pro input and output equal those of
    transformers' DepthProImageProcessor (skipped here: the hf extra brings no torchvision)."""
    pytest.importorskip("torchvision")
    import torch
    from transformers import DepthProForDepthEstimation, DepthProImageProcessor

    processor = DepthProImageProcessor(size={"height": 128, "width": 128})
    model = DepthProForDepthEstimation.from_pretrained(tiny["depth_pro"]).eval()
    image = Image.open(io.BytesIO(_frame(5))).convert("RGB")
    with torch.no_grad():
        outputs = model(**processor(images=image, return_tensors="pt"))
    expected = processor.post_process_depth_estimation(outputs, target_sizes=[(90, 160)])
    ours = load_depth_estimator(f"hf:{tiny['depth_pro']}", cache=False).estimate(_frame(5))
    assert np.allclose(ours.values, expected[0]["predicted_depth"].numpy(), rtol=1e-3)


def test_hf_mask_generation_loads_and_runs(tiny):
    """SAM prompted with a grid of points gives boolean masks at the frame's size."""
    segments = load_segmenter(f"hf:{tiny['sam']}", cache=False).segment(_frame(1))
    assert segments.masks.dtype == bool and segments.masks.shape[1:] == (90, 160)
    assert len(segments) <= 40 and segments.traversable is None


def test_depth_cache_hits_on_a_rerun(tiny, tmp_path):
    """The second estimate of the same frame comes from the cache, equal to the first."""
    cache = PerceptionCache(tmp_path / "cache.sqlite")
    spec = f"hf:{tiny['depth']}"
    first = CachedDepthEstimator(HFDepthEstimator(spec), cache).estimate(_frame(2))
    assert (cache.hits, cache.misses) == (0, 1)
    again = CachedDepthEstimator(HFDepthEstimator(spec), PerceptionCache(cache.path))
    second = again.estimate(_frame(2))
    assert again.cache.hits == 1 and again.cache.misses == 0
    assert np.array_equal(first.values, second.values) and second.kind == first.kind


def test_depth_of_weights_saved_again_is_a_miss(tiny, tmp_path):
    """A local model folder's weights saved again (another model under the same path): the
    cache never answers with the old model's depth; the same weights still hit (issue 28)."""
    import shutil

    folder = tmp_path / "model"
    shutil.copytree(tiny["depth"], folder)
    cache = PerceptionCache(tmp_path / "cache.sqlite")
    spec = f"hf:{folder}"
    CachedDepthEstimator(HFDepthEstimator(spec), cache).estimate(_frame(2))
    same = CachedDepthEstimator(HFDepthEstimator(spec), PerceptionCache(cache.path))
    same.estimate(_frame(2))
    assert (same.cache.hits, same.cache.misses) == (1, 0)
    (folder / "config.json").write_text((folder / "config.json").read_text() + "\n")
    other = CachedDepthEstimator(HFDepthEstimator(spec), PerceptionCache(cache.path))
    other.estimate(_frame(2))
    assert (other.cache.hits, other.cache.misses) == (0, 1)


def test_data_depth_precomputes_once(tiny, tmp_path):
    """`agrivln data depth` runs the estimator on every frame; a second run finds them cached."""
    from agrivln.world import generate_dataset

    root = tmp_path / "syn"
    generate_dataset(root, 1, scenes=["farm"], size=(64, 36), workers=1, progress=False)
    frames = list(root.glob("*/frames/*.jpg"))
    count = len(frames)
    distinct = len({f.read_bytes() for f in frames})  # frames of a robot standing still repeat
    cache = tmp_path / "depth.sqlite"
    result = precompute_depth(root, f"hf:{tiny['depth']}", cache_path=cache)
    assert result.frames == count and result.computed == distinct
    run = CliRunner().invoke(
        app,
        ["data", "depth", str(root), "--estimator", f"hf:{tiny['depth']}", "--cache", str(cache)],
    )
    assert run.exit_code == 0, run.output
    assert f"{count} frame(s): depth computed for 0, {count} already cached" in run.output
    bad = CliRunner().invoke(app, ["data", "depth", str(root), "--estimator", "nope:x"])
    assert bad.exit_code == 2 and "expected world:" in bad.output
