"""ArUco markers: cell patterns, the printable sheet, detection and its sub-pixel corners."""

import cv2
import numpy as np
import pytest
from PIL import Image

from phenomvs.errors import PhenoMVSError
from phenomvs.markers import (
    DICTIONARY_NAME,
    MARKER_CELLS,
    detect_markers,
    marker_cells,
    marker_count,
    marker_image,
    marker_sheet,
    refine_corners,
    to_gray,
)


def test_dictionary_and_cells():
    assert DICTIONARY_NAME == "DICT_4X4_50" and marker_count() == 50
    cells = marker_cells(7)
    assert cells.shape == (MARKER_CELLS, MARKER_CELLS)
    # The one-cell border is black, the 4 x 4 inside carries the code, and ids differ.
    assert not cells[0].any() and not cells[-1].any() and not cells[:, 0].any() and not cells[:, -1].any()
    assert cells[1:-1, 1:-1].any()
    assert not np.array_equal(marker_cells(7), marker_cells(8))
    with pytest.raises(PhenoMVSError, match="not in DICT_4X4_50"):
        marker_cells(50)


def test_marker_image_sizes():
    image = marker_image(3, 60, margin_cells=1.0)
    assert image.shape == (80, 80) and image.dtype == np.uint8
    assert (image[:10] == 255).all() and (image[10:12, 10:70] == 0).all()  # white margin, black border
    with pytest.raises(PhenoMVSError, match="at least 6 pixels"):
        marker_image(3, 5)


def _paste(marker_id, pixels, x0, y0, size=(240, 320)):
    canvas = np.full(size, 200, np.uint8)
    tile = marker_image(marker_id, pixels, margin_cells=1.5)
    margin = (tile.shape[0] - pixels) // 2
    canvas[y0 - margin:y0 - margin + tile.shape[0], x0 - margin:x0 - margin + tile.shape[1]] = tile
    return canvas


def test_detect_axis_aligned_marker_in_colmap_pixels():
    # The black square covers pixels x0 .. x0 + 59: in COLMAP's convention its edges are at x0 and x0 + 60.
    image = _paste(11, 60, 100, 70)
    found = detect_markers(image)
    assert list(found) == [11]
    expected = np.array([[100, 70], [160, 70], [160, 130], [100, 130]], dtype=float)
    assert np.abs(found[11] - expected).max() < 0.1


def test_detect_under_perspective_subpixel():
    """A marker warped by a homography (antialiased by 8x supersampling): corners within 0.15 px."""
    s = 8
    pixels = 48
    tile = marker_image(5, pixels * s, margin_cells=1.5).astype(np.float32)
    margin = (tile.shape[0] - pixels * s) / 2
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float32) * pixels * s + margin
    target = np.array([[70.3, 52.8], [171.6, 61.2], [160.1, 149.7], [58.4, 131.1]], dtype=np.float32)
    # Pixel (i, j) of the big image covers [j/s, (j+1)/s) in COLMAP pixels: centre (j + 0.5)/s.
    big_target = target * s - 0.5
    homography = cv2.getPerspectiveTransform(square - 0.5, big_target)  # both in OpenCV pixel coordinates
    big = cv2.warpPerspective(tile, homography, (320 * s, 240 * s), flags=cv2.INTER_LINEAR, borderValue=180)
    image = big.reshape(240, s, 320, s).mean(axis=(1, 3))
    image = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    found = detect_markers(image)
    assert list(found) == [5]
    error = np.linalg.norm(found[5] - target, axis=1)
    assert error.max() < 0.15, error
    # OpenCV's own sub-pixel corners are worse on the same image (they shrink the square).
    opencv = detect_markers(image, refine="subpix")[5]
    assert np.linalg.norm(opencv - target, axis=1).mean() > error.mean()


def test_refine_keeps_a_quad_it_cannot_measure():
    flat = np.full((100, 100), 128, np.uint8)
    quad = np.array([[20, 20], [60, 20], [60, 60], [20, 60]], dtype=float)
    assert np.array_equal(refine_corners(flat, quad), quad)


def test_detect_nothing_and_bad_images():
    assert detect_markers(np.full((120, 160, 3), 255, np.uint8)) == {}
    with pytest.raises(PhenoMVSError, match="at least 16 x 16"):
        detect_markers(np.zeros((8, 8), np.uint8))
    with pytest.raises(PhenoMVSError, match="unknown corner refinement"):
        detect_markers(np.zeros((64, 64), np.uint8), refine="magic")
    assert to_gray(np.zeros((20, 20, 3), np.float64)).dtype == np.uint8


def test_sheet_is_a4_at_scale_and_detectable(tmp_path):
    dpi = 150
    path = marker_sheet(tmp_path / "sheet.png", size_mm=40, ids=[0, 3, 9, 21], dpi=dpi)
    image = Image.open(path)
    assert image.size == (round(210 / 25.4 * dpi), round(297 / 25.4 * dpi))
    assert image.info["dpi"][0] == pytest.approx(dpi, rel=1e-3)  # PNG stores dots per metre
    gray = np.asarray(image.convert("L"))
    found = detect_markers(gray)
    assert sorted(found) == [0, 3, 9, 21]
    px_per_mm = dpi / 25.4
    for corners in found.values():
        sides = np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)
        assert np.abs(sides / px_per_mm - 40.0).max() < 0.5  # mm on paper
    # The scale bar: the longest black run on any row is 10 cm long.
    runs = []
    for row in gray[: int(40 * px_per_mm)]:
        dark = np.concatenate([[0], (row < 128).astype(np.int8), [0]])
        edges = np.flatnonzero(np.diff(dark))
        if len(edges):
            runs.append((edges[1::2] - edges[0::2]).max())
    assert max(runs) / px_per_mm == pytest.approx(100.0, abs=1.0)


def test_sheet_bad_requests(tmp_path):
    with pytest.raises(PhenoMVSError, match="do not fit"):
        marker_sheet(tmp_path / "a.png", size_mm=100, ids=list(range(20)))
    with pytest.raises(PhenoMVSError, match="repeat"):
        marker_sheet(tmp_path / "a.png", ids=[1, 1])
    with pytest.raises(PhenoMVSError, match=".png"):
        marker_sheet(tmp_path / "a.pdf")
    with pytest.raises(PhenoMVSError, match="between 10 and 150"):
        marker_sheet(tmp_path / "a.png", size_mm=2)
