"""mask="auto": the static mask outside the grain pack follows the container and the free surface."""

import numpy as np
import pytest

from piv.masks import MaskError, container_mask
from synthetic_data.flows import Uniform
from synthetic_data.pairs import disk_image_pair


def _container(seed=0):
    """A pack of 12 px disks filling a box with walls, a dark border and an empty top."""
    a, _ = disk_image_pair(Uniform(0.0, 0.0), (220, 260), seed=seed, disk_diameter_px=12.0, bit_depth=8,
                           draw_intruder=False)
    img = np.full(a.shape, 6, np.uint8)  # the dark room round the container
    pack = (slice(70, 205), slice(24, 236))
    img[pack] = a[pack]
    img[60:208, 17:20] = img[60:208, 240:243] = img[208:211, 17:243] = 30  # dim grey walls, 3 px (as in the
    # PeGS photograph), a few px from the grains
    return img, pack


def test_auto_mask_covers_walls_border_and_the_empty_top_but_not_the_pack():
    img, (rs, cs) = _container()
    m = container_mask([img])
    inner = np.zeros_like(m)
    inner[rs.start + 8:rs.stop - 8, cs.start + 8:cs.stop - 8] = True
    assert m[inner].mean() < 0.01  # the pack's interior is kept
    assert m[:60].all() and m[:, :14].all() and m[:, 246:].all()  # empty top, border
    assert m[100:200, 17:20].all() and m[100:200, 240:243].all() and m[208:211].all()  # walls
    edge = m[rs, cs].mean()
    assert edge < 0.1  # the outline hugs the pack


def test_auto_mask_refuses_a_blank_frame():
    with pytest.raises(MaskError, match="uniform"):
        container_mask([np.zeros((50, 50), np.uint8)])
    with pytest.raises(ValueError, match="scale_px"):
        container_mask([np.zeros((50, 50), np.uint8)], scale_px=0)


def test_run_piv_with_the_auto_mask(tmp_path):
    import cv2

    from piv.run import prepare

    folder = tmp_path / "f"
    folder.mkdir()
    img, _ = _container()
    for k in range(2):
        cv2.imwrite(str(folder / f"f{k}.png"), img)
    plan = prepare(folder, mask="auto", fps=1000.0, m_per_px=1e-4, origin_px=(0.0, 0.0),
                   settings={"windows": (32, 16)})
    assert plan.static_mask[:60].all() and not plan.static_mask[120, 120]
    assert plan.config["mask"] == "auto"
