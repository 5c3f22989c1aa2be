"""ArUco markers of known size: the dictionary, marker cell patterns, a printable sheet, and detection.

Printed markers placed beside the plant give a reconstruction its metric scale
(their known side) and its ground plane (their positions). One dictionary is
used everywhere: OpenCV's ``DICT_4X4_50`` (4 x 4 data cells inside a one-cell
black border, 50 ids).

Conventions
-----------
- The marker *side* is the side of the black square (border included), in
  metres (or millimetres where the name says ``_mm``); the white margin around
  it is not part of the side.
- Corners come in OpenCV's order: top-left, top-right, bottom-right,
  bottom-left of the marker image (clockwise on the image, y down).
- Pixel coordinates follow COLMAP: the centre of pixel (row i, column j) is
  (j + 0.5, i + 0.5). OpenCV's detector puts pixel centres at integers, so
  :func:`detect_markers` adds 0.5.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from phenomvs.errors import PhenoMVSError

#: Name of the dictionary (OpenCV's constant of the same name).
DICTIONARY_NAME = "DICT_4X4_50"
#: Cells along one side of a marker: 4 data cells and a one-cell black border on each side.
MARKER_CELLS = 6
#: Default printed side, mm.
DEFAULT_SIZE_MM = 40.0

A4_MM = (210.0, 297.0)  # width, height


def dictionary() -> cv2.aruco.Dictionary:
    """OpenCV's ``DICT_4X4_50`` dictionary."""
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, DICTIONARY_NAME))


def marker_count() -> int:
    """How many ids the dictionary has (ids 0 .. count - 1)."""
    return int(dictionary().bytesList.shape[0])


def _check_id(marker_id: int) -> int:
    if not 0 <= int(marker_id) < marker_count():
        raise PhenoMVSError(f"marker id {marker_id} is not in {DICTIONARY_NAME} (ids 0 to {marker_count() - 1})")
    return int(marker_id)


def marker_cells(marker_id: int) -> np.ndarray:
    """The marker's cells (6, 6) bool, True = white, row 0 at the top of the marker image."""
    cells = cv2.aruco.generateImageMarker(dictionary(), _check_id(marker_id), MARKER_CELLS, borderBits=1)
    return cells > 127


def marker_image(marker_id: int, pixels: int, margin_cells: float = 0.0) -> np.ndarray:
    """The marker as a uint8 grey image, black square ``pixels`` wide, with an optional white margin.

    Parameters
    ----------
    marker_id : id in the dictionary
    pixels : side of the black square, pixels (at least 6, one pixel a cell)
    margin_cells : width of the white margin around it, in cells

    Returns
    -------
    (S, S) uint8, 0 black and 255 white, S = pixels + 2 * round(margin_cells * pixels / 6)
    """
    if int(pixels) < MARKER_CELLS:
        raise PhenoMVSError(f"a marker needs at least {MARKER_CELLS} pixels a side, got {pixels}")
    pixels = int(pixels)
    cells = marker_cells(marker_id)
    # Nearest-cell lookup for each pixel centre, so any size is exact to a pixel.
    index = np.minimum(((np.arange(pixels) + 0.5) * MARKER_CELLS / pixels).astype(int), MARKER_CELLS - 1)
    image = np.where(cells[np.ix_(index, index)], 255, 0).astype(np.uint8)
    margin = int(round(margin_cells * pixels / MARKER_CELLS))
    if margin > 0:
        image = np.pad(image, margin, constant_values=255)
    return image


def _font(size_px: int) -> ImageFont.ImageFont:
    return ImageFont.load_default(size=max(8, int(size_px)))


def marker_sheet(path: str | Path, size_mm: float = DEFAULT_SIZE_MM, ids=None, dpi: int = 300) -> Path:
    """Write a printable A4 sheet (PNG at ``dpi``) of markers ``size_mm`` wide, labelled, with a 10 cm scale bar.

    The markers sit in a grid, each in a white margin of one and a half cells and
    labelled with its id; the page says which dictionary and size they are,
    and a 10 cm bar lets a person check the print scale with a ruler.

    Parameters
    ----------
    path : output ``.png``
    size_mm : side of each marker's black square, mm
    ids : marker ids (default: as many from 0 up as fit the page)
    dpi : print resolution, dots per inch

    Returns
    -------
    the path written
    """
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise PhenoMVSError(f"{path}: the marker sheet is written as .png")
    if not 72 <= int(dpi) <= 1200:
        raise PhenoMVSError(f"dpi must be between 72 and 1200, got {dpi}")
    if not 10.0 <= float(size_mm) <= 150.0:
        raise PhenoMVSError(f"marker size must be between 10 and 150 mm, got {size_mm}")
    dpi = int(dpi)
    px_per_mm = dpi / 25.4
    page_w, page_h = (int(round(side * px_per_mm)) for side in A4_MM)
    marker_px = int(round(size_mm * px_per_mm))
    margin_px = int(round(1.5 * marker_px / MARKER_CELLS))  # white quiet zone: one and a half cells
    label_px = int(round(5 * px_per_mm))
    page_margin = int(round(12 * px_per_mm))
    header_px = int(round(30 * px_per_mm))  # title and scale bar
    cell_w = marker_px + 2 * margin_px
    cell_h = cell_w + label_px
    columns = max(1, (page_w - 2 * page_margin) // cell_w)
    rows = max(1, (page_h - 2 * page_margin - header_px) // cell_h)
    capacity = columns * rows
    if ids is None:
        ids = list(range(min(capacity, marker_count())))
    ids = [_check_id(i) for i in ids]
    if not ids:
        raise PhenoMVSError("no marker ids to print")
    if len(set(ids)) != len(ids):
        raise PhenoMVSError("marker ids repeat: each printed marker needs its own id")
    if len(ids) > capacity:
        raise PhenoMVSError(f"{len(ids)} markers of {size_mm:g} mm do not fit one A4 page (at most {capacity}); "
                            "print fewer ids or smaller markers")

    page = Image.new("L", (page_w, page_h), 255)
    draw = ImageDraw.Draw(page)
    title = _font(int(4 * px_per_mm))
    small = _font(int(3 * px_per_mm))
    draw.text((page_margin, page_margin),
              f"PhenoMVS markers  {DICTIONARY_NAME}  side {size_mm:g} mm (black square)", fill=0, font=title)
    draw.text((page_margin, page_margin + int(6 * px_per_mm)),
              "Print at 100 % (no fit-to-page). The bar below must measure 10 cm.", fill=0, font=small)
    bar_top = page_margin + int(13 * px_per_mm)
    bar_len = int(round(100 * px_per_mm))
    bar_h = int(round(3 * px_per_mm))
    draw.rectangle([page_margin, bar_top, page_margin + bar_len - 1, bar_top + bar_h - 1], fill=0)
    for cm in range(11):  # centimetre ticks
        x = page_margin + int(round(cm * 10 * px_per_mm))
        x = min(x, page_margin + bar_len - 1)
        draw.line([x, bar_top + bar_h, x, bar_top + bar_h + int(2 * px_per_mm)], fill=0, width=max(1, dpi // 150))
    draw.text((page_margin + bar_len + int(3 * px_per_mm), bar_top - int(0.5 * px_per_mm)), "10 cm", fill=0,
              font=title)

    grid_left = page_margin + (page_w - 2 * page_margin - columns * cell_w) // 2
    grid_top = page_margin + header_px
    for k, marker_id in enumerate(ids):
        row, column = divmod(k, columns)
        x0, y0 = grid_left + column * cell_w, grid_top + row * cell_h
        page.paste(Image.fromarray(marker_image(marker_id, marker_px, margin_cells=1.5)), (x0, y0))
        draw.text((x0 + margin_px, y0 + cell_w), f"id {marker_id}", fill=0, font=small)
    path.parent.mkdir(parents=True, exist_ok=True)
    page.save(path, dpi=(dpi, dpi))
    return path


def detector(refine: str = "subpix") -> cv2.aruco.ArucoDetector:
    """An ArUco detector for the dictionary with OpenCV's corner refinement ``subpix``, ``contour``,
    ``apriltag`` or ``none``."""
    parameters = cv2.aruco.DetectorParameters()
    methods = {"subpix": cv2.aruco.CORNER_REFINE_SUBPIX, "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
               "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG, "none": cv2.aruco.CORNER_REFINE_NONE}
    if refine not in methods:
        raise PhenoMVSError(f"unknown corner refinement {refine!r}; use one of lines, {', '.join(methods)}")
    parameters.cornerRefinementMethod = methods[refine]
    return cv2.aruco.ArucoDetector(dictionary(), parameters)


def to_gray(image: np.ndarray) -> np.ndarray:
    """A uint8 grey image from (H, W) grey or (H, W, 3) colour (any channel order: the weights barely matter)."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        image = np.clip(image, 0, 255).astype(np.uint8)
    if image.ndim == 3 and image.shape[2] in (3, 4):
        image = cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY)
    if image.ndim != 2 or min(image.shape) < 16:
        raise PhenoMVSError(f"detect_markers needs an image of at least 16 x 16 pixels, got shape {image.shape}")
    return image


def _bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Image values at real positions (OpenCV convention: pixel centres at integers), clamped at the border."""
    h, w = image.shape
    x = np.clip(x, 0.0, w - 1.001)
    y = np.clip(y, 0.0, h - 1.001)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = x - x0, y - y0
    top = image[y0, x0] * (1 - fx) + image[y0, x0 + 1] * fx
    bottom = image[y0 + 1, x0] * (1 - fx) + image[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def _edge_line(image: np.ndarray, a: np.ndarray, b: np.ndarray, outward: np.ndarray,
               reach: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The straight edge between the black border and the white margin near side a-b: (point, unit direction)."""
    length = float(np.linalg.norm(b - a))
    along = np.linspace(0.12, 0.88, int(np.clip(length, 8, 64)))
    offsets = np.arange(-reach, reach + 1e-9, 0.25)
    base = a[None, :] + along[:, None] * (b - a)[None, :]
    xs = base[:, 0:1] + offsets[None, :] * outward[0]
    ys = base[:, 1:2] + offsets[None, :] * outward[1]
    profile = _bilinear(image, xs, ys)  # (samples, offsets): black inside, white outside
    ends = max(1, len(offsets) // 6)
    dark, light = profile[:, :ends].mean(axis=1), profile[:, -ends:].mean(axis=1)
    level = 0.5 * (dark + light)
    above = profile >= level[:, None]
    # The first offset where the profile reaches the mid level, interpolated between samples.
    first = np.argmax(above, axis=1)
    good = (light - dark > 25.0) & (first > 0) & above.any(axis=1)
    if good.sum() < 4:
        return None
    rows = np.flatnonzero(good)
    i = first[rows]
    lo, hi = profile[rows, i - 1], profile[rows, i]
    frac = (level[rows] - lo) / np.maximum(hi - lo, 1e-6)
    crossing = offsets[i - 1] + frac * (offsets[i] - offsets[i - 1])
    points = base[rows] + crossing[:, None] * outward[None, :]
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre)
    return centre, vt[0]


def refine_corners(image: np.ndarray, quad: np.ndarray) -> np.ndarray:
    """Corners (4, 2) of a marker quad refined as intersections of straight lines fitted to its four outer edges.

    Each edge is located to a fraction of a pixel where the grey level crosses
    halfway from the black border to the white margin, along many short
    profiles across it; a pinhole camera keeps the edges straight, so the
    fitted lines meet at the true corners. Unlike a saddle-point search
    (OpenCV's ``cornerSubPix``), this does not pull the corners of a
    convex black square inwards. OpenCV's pixel convention in and out; a side
    that cannot be measured keeps the input corners.
    """
    quad = np.asarray(quad, dtype=np.float64).reshape(4, 2)
    image = image.astype(np.float32)
    centroid = quad.mean(axis=0)
    side = min(float(np.linalg.norm(quad[(k + 1) % 4] - quad[k])) for k in range(4))
    reach = float(np.clip(0.6 * side / MARKER_CELLS, 1.0, 8.0))  # stay within the one-cell black border
    lines = []
    for k in range(4):
        a, b = quad[k], quad[(k + 1) % 4]
        direction = (b - a) / max(np.linalg.norm(b - a), 1e-9)
        outward = np.array([direction[1], -direction[0]])
        if outward @ (0.5 * (a + b) - centroid) < 0:
            outward = -outward
        line = _edge_line(image, a, b, outward, reach)
        if line is None:
            return quad
        lines.append(line)
    refined = np.empty((4, 2))
    for k in range(4):  # corner k joins side k - 1 (from corner k - 1) and side k
        (p, u), (q, v) = lines[k - 1], lines[k]
        matrix = np.column_stack([u, -v])
        if abs(np.linalg.det(matrix)) < 1e-6:
            return quad
        s = np.linalg.solve(matrix, q - p)
        refined[k] = p + s[0] * u
    # Acute corners of small, slanted markers can be pixels off in OpenCV's estimate; further than that is a wild fit.
    if np.abs(refined - quad).max() > max(2.0, 1.5 * side / MARKER_CELLS):
        return quad
    return refined


def detect_markers(image: np.ndarray, refine: str = "lines", ids=None, min_side_px: float = 10.0) -> dict[int, np.ndarray]:
    """Find the dictionary's markers in an image.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8
    refine : corner refinement: ``lines`` (default: OpenCV's sub-pixel corners, then
        :func:`refine_corners`) or one of OpenCV's (see :func:`detector`)
    ids : the ids that may be present (those printed), or None for any; others are dropped
    min_side_px : markers whose shortest side is shorter are dropped: with cells under
        about 1.7 px the code is misread now and then (a false id) and the corners are poor

    Returns
    -------
    marker id -> corners (4, 2) float64, pixels in COLMAP's convention
    (OpenCV's corner + 0.5), OpenCV's corner order. A marker id seen twice
    in one image is dropped (it cannot be told apart).
    """
    gray = to_gray(image)
    ids_wanted = None if ids is None else {int(i) for i in ids}
    corners, found_ids, _ = detector("subpix" if refine == "lines" else refine).detectMarkers(gray)
    if found_ids is None:
        return {}
    found_ids = found_ids.ravel().tolist()
    found = {}
    for marker_id, quad in zip(found_ids, corners):
        if found_ids.count(marker_id) != 1:
            continue
        quad = quad.reshape(4, 2).astype(np.float64)
        if ids_wanted is not None and marker_id not in ids_wanted:
            continue
        if np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1).min() < min_side_px:
            continue
        if refine == "lines":
            quad = refine_corners(gray, quad)
        found[int(marker_id)] = quad + 0.5
    return found
