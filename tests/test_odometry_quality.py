"""Quality score of a motion and the detector on images without features."""
import numpy as np
import pytest

from visnav.odometry.features import Detector, FeatureConfig
from visnav.odometry.quality import image_spread, quality_score

SHAPE = (400, 800)


def _spread_points(rng, n):
    return np.stack([rng.uniform(0, SHAPE[1], n), rng.uniform(0, SHAPE[0], n)], axis=1)


def test_image_spread_counts_occupied_cells():
    rng = np.random.default_rng(0)
    assert image_spread(_spread_points(rng, 500), SHAPE) == 1.0
    corner = rng.uniform(0, 90, size=(500, 2))                 # all in one cell of the 4 x 4 grid
    assert image_spread(corner, SHAPE) == pytest.approx(1 / 8)


def test_quality_falls_with_each_degradation():
    rng = np.random.default_rng(1)
    xy = _spread_points(rng, 300)
    good = quality_score(300, 310, xy, SHAPE, 0.5, 150, 1.0, near=200)
    assert 0.9 < good <= 1
    worse = {
        "few inliers": quality_score(60, 62, xy[:60], SHAPE, 0.5, 150, 1.0, near=60),
        "low inlier ratio": quality_score(300, 900, xy, SHAPE, 0.5, 150, 1.0, near=200),
        "bunched in the image": quality_score(300, 310, xy * 0.2, SHAPE, 0.5, 150, 1.0, near=200),
        "all far": quality_score(300, 310, xy, SHAPE, 0.5, 150, 1.0, near=5),
        "large residual": quality_score(300, 310, xy, SHAPE, 2.5, 150, 1.0, near=200),
    }
    for what, q in worse.items():
        assert 0 <= q < 0.5 * good, what
    assert quality_score(0, 10, xy[:0], SHAPE, np.nan, 150, 1.0) == 0.0


@pytest.mark.parametrize("detector", ["sift", "harris"])
def test_blank_image_gives_no_features_not_an_error(detector):
    feats = Detector(FeatureConfig(detector=detector, equalize=True))(np.full((120, 160), 90, np.uint8))
    assert len(feats) == 0 and feats.xy.shape == (0, 2)
    assert detector == "harris" or feats.descriptors.shape == (0, 128)


def test_sift_describes_only_the_selected_points():
    rng = np.random.default_rng(2)
    img = (rng.random((240, 320)) * 255).astype(np.uint8)
    xy, features_of = Detector().detect(img)
    keep = np.arange(0, len(xy), 3)
    sub, full = features_of(keep), features_of(np.arange(len(xy)))
    assert len(xy) > 50 and len(sub) == len(keep)
    np.testing.assert_array_equal(sub.descriptors, full.descriptors[keep])
    np.testing.assert_array_equal(sub.xy, xy[keep])
