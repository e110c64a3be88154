"""Rigid part templates: carry an object's ambiguous parts with its confidently coloured part.

The colour tracker decides each pixel by a colour posterior, which fails on the parts of an object
whose colour the background shares: the bottle's grey cap in front of grey shelf posts scores about
0.55, drops out of the mask when the flow prior misses it for a step, and is never found again;
and a grey board touching the cap is taken for it. Objects here are rigid, so the parts keep their
place relative to each other. At t=0 a :class:`RigidTemplate` records, per camera, where each
pixel of the object that is *not* confidently coloured lies, relative to an :class:`Anchor` of the
confident part (its top edge, centre and width, which a grasp from the side or below leaves
visible), and that pixel's colour. At every later step the anchor is measured again, the template
is placed by it (shifted and scaled by the width ratio), and

- a placed pixel whose colour is within ``tolerance`` of its t=0 colour joins the mask (the lost
  cap comes back), and
- an ambiguous-coloured mask pixel farther than ``margin`` from every placed pixel leaves it (the
  board next to the cap does not join).

Nothing happens on a step whose anchor cannot be measured: the confident part is too small, at
the image border, or has robot pixels right above its top edge (the top may be hidden). Measured
on ``benchmarks/masks.py`` (``flow:rigid``); it is an option of
:class:`~mmil.transforms.trackers.FlowColorTracker`, off by default so that masks of existing runs
stay what they were.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .detectors import largest_component

#: Colour posterior above which a pixel counts as confidently the object's.
CONFIDENT = 0.8
#: Rows (at 96 rows) below the top edge over which the anchor's centre is measured.
_BAND = 6
#: Fewest confident pixels that can anchor a template, and fewest ambiguous ones worth one.
_MIN_ANCHOR, _MIN_PARTS = 12, 4


@dataclass(frozen=True)
class Anchor:
    """Where the confident part is: top edge row, centre column and width, in pixels."""

    top: int
    centre: float
    width: float


def find_anchor(part: np.ndarray, robot: np.ndarray | None) -> Anchor | None:
    """The anchor of the confident region ``part`` (bool ``(H, W)``), or None when it cannot be
    measured (module docstring); ``robot`` is the robot mask when the frame has one.

    The width is the 75th percentile of the region's row lengths (a thin highlight on top does
    not count) and the top edge the first row at least 0.6 of that wide (the shoulder, not the
    neck), so occlusion from below or from the side changes neither.
    """
    ys, xs = np.nonzero(part)
    if ys.size < _MIN_ANCHOR or xs.min() <= 0 or xs.max() >= part.shape[1] - 1:
        return None
    first = ys.min()
    rows = np.bincount(ys - first)
    # Row lengths of the upper half only: a same-coloured object merged below or beside the
    # lower part (the look-alikes next to the bottle are shorter) does not widen the anchor.
    upper = rows[: max(1, (len(rows) + 1) // 2)]
    width = float(np.percentile(upper[upper > 0], 75))
    if width < 3:
        return None
    top = first + int(np.flatnonzero(rows >= 0.6 * width)[0])
    if top <= 1:
        return None
    band = (ys >= top) & (ys <= top + max(2, round(_BAND * part.shape[0] / 96)))
    x0, x1 = int(xs[band].min()), int(xs[band].max())
    if robot is not None and robot[max(0, top - 3) : top, x0 : x1 + 1].any():
        return None
    return Anchor(int(top), float(xs[band].mean()), width)


class RigidTemplate:
    """The ambiguous-coloured pixels of one object in one camera, relative to its anchor.

    Kept as a patch in t=0 pixels (their mask and colours) with its place relative to the
    anchor; a later anchor places it shifted and resized by the ratio of the widths (nearest
    neighbour, so the colours compared are t=0 colours).

    Args:
        patch: bool ``(h, w)``, the ambiguous pixels within their bounding box at t=0.
        colours: uint8 ``(h, w, 3)``, the t=0 image over that box.
        origin: (row, column) of the box's corner minus the anchor's (top, centre), at t=0.
        width: The anchor's width at t=0.
        tolerance: Largest per-channel difference from its t=0 colour at which a placed pixel
            joins the mask.
        margin: Pixels around the placed template where ambiguous-coloured mask pixels may stay.

    Examples:
        >>> mask = np.zeros((24, 24), bool); mask[6:20, 8:14] = True   # body
        >>> mask[2:6, 10:12] = True                                      # cap
        >>> colour = np.where(mask, 0.95, 0.0); colour[2:6, 10:12] = 0.5
        >>> rgb = np.zeros((24, 24, 3), np.uint8); rgb[2:6, 10:12] = 180
        >>> template = RigidTemplate.fit(mask, colour, rgb, None)
        >>> int(template.patch.sum())
        8
        >>> moved = np.zeros_like(mask); moved[8:22, 9:15] = True      # the body, 2 down 1 right
        >>> rgb2 = np.zeros_like(rgb); rgb2[4:8, 11:13] = 180           # the cap came along
        >>> out = template.apply(moved, np.where(moved, 0.95, 0.3), rgb2, np.zeros_like(mask), None)
        >>> bool(out[4:8, 11:13].all())
        True
    """

    def __init__(
        self,
        patch: np.ndarray,
        colours: np.ndarray,
        origin: tuple[float, float],
        width: float,
        tolerance: int = 40,
        margin: int = 1,
    ) -> None:
        self.patch = patch
        self.colours = colours
        self.origin = origin
        self.width = width
        self.tolerance = tolerance
        self.margin = margin

    @classmethod
    def fit(
        cls,
        mask: np.ndarray,
        colour: np.ndarray,
        rgb: np.ndarray,
        robot: np.ndarray | None,
        **kwargs,
    ) -> RigidTemplate | None:
        """The template of the object whose confident part is largest in the t=0 ``mask``
        (posterior ``colour``, image ``rgb``); None when the object has no ambiguous part or no
        measurable anchor."""
        part = largest_component(mask & (colour > CONFIDENT))
        anchor = find_anchor(part, robot)
        if anchor is None:
            return None
        _, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        own = np.isin(labels, np.unique(labels[part]))  # the object the part belongs to
        weak = own & ~(colour > CONFIDENT)
        ys, xs = np.nonzero(weak)
        if ys.size < _MIN_PARTS:
            return None
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        origin = (float(y0 - anchor.top), float(x0 - anchor.centre))
        return cls(weak[y0:y1, x0:x1], rgb[y0:y1, x0:x1], origin, anchor.width, **kwargs)

    def apply(
        self,
        fg: np.ndarray,
        colour: np.ndarray,
        rgb: np.ndarray,
        robot: np.ndarray,
        known_robot: np.ndarray | None,
    ) -> np.ndarray:
        """``fg`` with the template's parts brought back and stray ambiguous pixels removed;
        ``fg`` itself when this step's anchor cannot be measured. ``robot`` is never object;
        ``known_robot`` is the robot mask if the frame has one (else None)."""
        confident = fg & (colour > CONFIDENT)
        part = largest_component(confident)
        anchor = find_anchor(part, known_robot)
        if anchor is None:
            return fg
        placed, reference, (y0, x0) = self._placed(anchor)
        h, w = fg.shape
        # The placed box, clipped to the image.
        top, left = max(y0, 0), max(x0, 0)
        bottom, right = min(y0 + placed.shape[0], h), min(x0 + placed.shape[1], w)
        if bottom <= top or right <= left:
            return fg
        placed = placed[top - y0 : bottom - y0, left - x0 : right - x0]
        reference = reference[top - y0 : bottom - y0, left - x0 : right - x0]
        seen = rgb[top:bottom, left:right].astype(np.int16)
        same = placed & (np.abs(seen - reference.astype(np.int16)).max(-1) <= self.tolerance)
        out = fg.copy()
        out[top:bottom, left:right] |= same
        out &= ~robot
        if self.margin:
            side = 2 * self.margin + 1
            where = np.zeros_like(fg)
            where[top:bottom, left:right] = placed
            near = cv2.dilate(where.astype(np.uint8), np.ones((side, side), np.uint8))
            beside = cv2.dilate(part.astype(np.uint8), np.ones((3, 3), np.uint8))
            out &= confident | near.astype(bool) | beside.astype(bool)
        return out

    def _placed(self, anchor: Anchor) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
        """The patch and its colours resized to ``anchor``'s scale, and the box's corner."""
        scale = anchor.width / self.width
        ph, pw = self.patch.shape
        size = (max(1, round(pw * scale)), max(1, round(ph * scale)))
        patch = cv2.resize(self.patch.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
        colours = cv2.resize(self.colours, size, interpolation=cv2.INTER_NEAREST)
        corner = (
            round(anchor.top + self.origin[0] * scale),
            round(anchor.centre + self.origin[1] * scale),
        )
        return patch.astype(bool), colours, corner
