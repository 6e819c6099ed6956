"""Targets and obstacles for the visuo-dynamic controller (seeds/001, "Controller design").

The paper's controller matches the model's predicted images, Otsu-thresholded, to target shapes:
a frame of held-out data, a hand-drawn shape, a tip point, or a sequence of those at given
times; obstacles are drawn masks whose overlap with the robot's (black) pixels costs a lot.

Everything here works on boolean masks of the model's image size (H = W): ``True`` is a robot
pixel (dark in the image). A :class:`Target` turns into a *schedule* for a horizon: a list of
``(frame index, goal)`` pairs, where a goal (:class:`ShapeGoal` or :class:`TipGoal`) scores one
predicted mask. The controller (:mod:`host.control.visuo_control`) sums the goals' costs at
their frames (the paper's ``sum_j C(Psi_des_j, Psi_hat_j)``) and plots, for every frame, the cost
relative to the next goal in time (the paper's "MSE relative to next target in time").

Frame times: horizon frame k is at k * dt after the horizon starts (after the settle steps); a
goal "at t_s" is frame round(t_s / dt), and a goal with no time is the last frame.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from host.errors import SoftLoopError


class ControlError(SoftLoopError):
    """The visuo-dynamic controller was asked something it cannot do: wrong sizes, bad bounds,
    a target or obstacle that does not fit the model's images."""


# --------------------------------------------------------------------------------------------
# masks

def otsu_mask(img) -> np.ndarray:
    """Robot pixels of an image (float in [0, 1], or uint8 / uint16; black robot on white):
    Otsu's threshold on the 8-bit image (cv2.THRESH_OTSU), robot = the dark class.

    An image with almost no contrast (max - min < 8 grey levels: a blank background, no robot in
    view) has no two classes for Otsu to split; it is thresholded at mid-grey instead, so a blank
    white frame has no robot pixels rather than all of them.
    """
    raw = np.asarray(img)
    if raw.ndim != 2:
        raise ControlError(f"otsu_mask takes one 2-D image, got an array of shape {raw.shape}")
    if raw.dtype == np.uint8:
        a8 = raw
    elif raw.dtype == np.uint16:
        a8 = (raw // 257).astype(np.uint8)
    else:
        a = raw.astype(np.float32)
        if not np.all(np.isfinite(a)):
            raise ControlError("the image has non-finite pixels (NaN or inf): cannot threshold it")
        a8 = np.clip(a * 255.0 + 0.5, 0, 255).astype(np.uint8)
    lo, hi = int(a8.min()), int(a8.max())
    if hi - lo < 8:
        return a8 < 128
    thr, _ = cv2.threshold(a8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return a8 <= thr


def otsu_masks(frames) -> np.ndarray:
    """:func:`otsu_mask` of every frame of a (..., H, W) stack, each frame its own threshold."""
    a = np.asarray(frames, dtype=np.float32)
    if a.ndim < 2:
        raise ControlError(f"otsu_masks takes a stack of (..., H, W) frames, got shape {a.shape}")
    flat = a.reshape(-1, a.shape[-2], a.shape[-1])
    out = np.empty(flat.shape, dtype=bool)
    for i in range(flat.shape[0]):
        out[i] = otsu_mask(flat[i])
    return out.reshape(a.shape)


def check_mask(mask, image_size: int, what: str = "mask") -> np.ndarray:
    """``mask`` as a bool (image_size, image_size) array, or a ControlError naming both sizes."""
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ControlError(f"the {what} must be a 2-D image, got an array of shape {m.shape}")
    if m.shape != (image_size, image_size):
        raise ControlError(f"the {what} is {m.shape[1]}x{m.shape[0]} pixels but the model's images are "
                           f"{image_size}x{image_size}: draw it at the model's size (or resize it explicitly)")
    if m.dtype != bool:
        m = m > 0.5 if np.issubdtype(m.dtype, np.floating) else m != 0
    return m


def mask_mse(pred_mask, target_mask) -> float:
    """The paper's thresholded MSE: mean over pixels of (pred - target)^2 on 0/1 masks, i.e. the
    fraction of pixels where the two disagree."""
    return float(np.count_nonzero(np.logical_xor(pred_mask, target_mask))) / float(np.asarray(pred_mask).size)


def tip_pixel(mask, base) -> tuple[float, float] | None:
    """The robot's tip: its pixel farthest from ``base`` (u, v) (ties: the first in row-major
    order), or None where the mask has no robot pixel."""
    vs, us = np.nonzero(mask)
    if us.size == 0:
        return None
    d2 = (us - base[0]) ** 2 + (vs - base[1]) ** 2
    i = int(np.argmax(d2))
    return float(us[i]), float(vs[i])


# --------------------------------------------------------------------------------------------
# goals: one scored frame

class ShapeGoal:
    """Match a robot shape: cost = thresholded MSE (:func:`mask_mse`) of the predicted mask."""

    kind = "shape"

    def __init__(self, mask, image_size: int):
        self.image_size = int(image_size)
        self.mask = check_mask(mask, self.image_size, "target mask")

    def cost(self, pred_mask) -> float:
        return mask_mse(pred_mask, self.mask)

    def drawing(self) -> np.ndarray:
        return self.mask


class TipGoal:
    """Put the tip on a pixel: cost = squared pixel distance between the predicted tip (robot
    pixel farthest from ``base``) and ``point``, divided by image_size^2. A frame with no robot
    pixel costs 2 (the image diagonal squared, normalised)."""

    kind = "tip"
    NO_ROBOT_COST = 2.0

    def __init__(self, point, image_size: int, base=None):
        self.image_size = int(image_size)
        n = self.image_size
        self.point = _check_point(point, n, "tip target point")
        self.base = _check_point(base, n, "base point") if base is not None else ((n - 1) / 2.0, 0.0)

    def cost(self, pred_mask) -> float:
        tip = tip_pixel(pred_mask, self.base)
        if tip is None:
            return self.NO_ROBOT_COST
        return ((tip[0] - self.point[0]) ** 2 + (tip[1] - self.point[1]) ** 2) / float(self.image_size ** 2)

    def drawing(self, radius: int = 2) -> np.ndarray:
        img = np.zeros((self.image_size, self.image_size), np.uint8)
        cv2.circle(img, (int(round(self.point[0])), int(round(self.point[1]))), radius, 255, -1)
        return img > 0


def _check_point(p, n: int, what: str) -> tuple[float, float]:
    try:
        u, v = (float(p[0]), float(p[1]))
    except (TypeError, IndexError, ValueError):
        raise ControlError(f"the {what} must be a pixel (u, v), got {p!r}") from None
    if not (math.isfinite(u) and math.isfinite(v) and 0 <= u <= n - 1 and 0 <= v <= n - 1):
        raise ControlError(f"the {what} ({u}, {v}) is outside the model's {n}x{n} image")
    return u, v


# --------------------------------------------------------------------------------------------
# targets

def frame_index(t_s: float | None, horizon_steps: int, dt: float) -> int:
    """Horizon frame of time t_s (s after the horizon starts): round(t_s / dt); None is the last
    frame; t_s up to horizon_steps * dt maps onto the last frame; later or negative is refused."""
    if t_s is None:
        return horizon_steps - 1
    t = float(t_s)
    if not math.isfinite(t) or t < 0 or t > horizon_steps * dt + 0.5 * dt:
        raise ControlError(f"target time {t_s} s is outside the horizon [0, {horizon_steps * dt:.3f}] s "
                           f"({horizon_steps} steps of {dt:.4f} s): lengthen the horizon or move the target")
    return min(int(round(t / dt)), horizon_steps - 1)


class Target:
    """A control goal over a horizon. Subclasses give :meth:`schedule`."""

    image_size: int
    name: str = "target"

    def schedule(self, horizon_steps: int, dt: float) -> list[tuple[int, object]]:
        """(horizon frame, goal) pairs, sorted by frame; a goal has cost(mask) and drawing()."""
        raise NotImplementedError

    def masks_at(self, frames: Sequence[int], horizon_steps: int, dt: float) -> list[np.ndarray]:
        """The target drawing that frame k is scored against (the next goal in time at or after
        k, the last goal after the last): a shape's mask, a tip goal's small disc."""
        sch = self.schedule(horizon_steps, dt)
        return [_next_goal(sch, int(k)).drawing() for k in frames]

    def describe(self) -> dict:
        return {"kind": type(self).__name__, "name": self.name, "image_size": self.image_size}


def _next_goal(sch, k: int):
    for f, g in sch:
        if f >= k:
            return g
    return sch[-1][1]


class ShapeTarget(Target):
    """A static shape (bool mask, image_size x image_size) to reach at ``at_s`` (default: the end
    of the horizon). Build one from a held-out frame (:meth:`from_image`) or a drawn PNG
    (:meth:`from_png`)."""

    def __init__(self, mask, image_size: int, at_s: float | None = None, name: str = "shape"):
        self.image_size = int(image_size)
        self.goal = ShapeGoal(mask, self.image_size)
        self.at_s = at_s
        self.name = name

    @property
    def mask(self) -> np.ndarray:
        return self.goal.mask

    @classmethod
    def from_image(cls, img, image_size: int, at_s: float | None = None, name: str = "held-out frame"):
        """A frame of held-out data (float [0, 1] or 8/16-bit, the model's size): its Otsu mask."""
        a = np.asarray(img)
        check_mask(np.zeros(a.shape, bool), image_size, "target image")
        return cls(otsu_mask(a), image_size, at_s, name)

    @classmethod
    def from_png(cls, path, image_size: int, at_s: float | None = None, resize: bool = False,
                 name: str | None = None):
        """A drawn shape (:func:`read_png_mask`)."""
        return cls(read_png_mask(path, image_size, resize), image_size, at_s, name or Path(path).name)

    def schedule(self, horizon_steps: int, dt: float):
        return [(frame_index(self.at_s, horizon_steps, dt), self.goal)]

    def describe(self) -> dict:
        return {**super().describe(), "at_s": self.at_s, "robot_pixels": int(self.mask.sum())}


class TipTarget(Target):
    """Tip tracking: the tip (robot pixel farthest from ``base``, default the image's top centre,
    where the arm hangs from) at a pixel ``point`` (u, v) at ``at_s`` (default the end), or, with
    ``points = [(t_s, (u, v)), ...]``, at each point at its time."""

    def __init__(self, image_size: int, point=None, at_s: float | None = None, points=None, base=None,
                 name: str = "tip"):
        self.image_size = int(image_size)
        if (point is None) == (points is None):
            raise ControlError("a tip target takes either one point (u, v) or points = [(t_s, (u, v)), ...]")
        pts = [(at_s, point)] if points is None else list(points)
        if not pts:
            raise ControlError("a tip target needs at least one point")
        self.points = [(t, TipGoal(p, self.image_size, base)) for t, p in pts]
        self.base = self.points[0][1].base
        self.name = name

    def schedule(self, horizon_steps: int, dt: float):
        return _sorted_unique([(frame_index(t, horizon_steps, dt), g) for t, g in self.points])

    def describe(self) -> dict:
        return {**super().describe(), "base": list(self.base),
                "points": [{"t_s": t, "uv": list(g.point)} for t, g in self.points]}


class SequenceTarget(Target):
    """Shapes (and/or tip points) in sequence: ``items = [(t_s, goal), ...]`` where goal is a bool
    mask, a :class:`ShapeTarget` or :class:`TipTarget` (its goals are used at t_s), or a
    ShapeGoal/TipGoal. Cost: the sum of the goals' costs at their frames."""

    def __init__(self, items, image_size: int, name: str = "sequence"):
        self.image_size = int(image_size)
        self.items = []
        for it in items:
            try:
                t, g = it
            except (TypeError, ValueError):
                raise ControlError(f"a sequence target takes (t_s, mask) pairs, got {it!r}") from None
            if isinstance(g, (ShapeGoal, TipGoal)):
                goal = g
            elif isinstance(g, ShapeTarget):
                goal = g.goal
            elif isinstance(g, TipTarget):
                goal = g.points[-1][1]
            else:
                goal = ShapeGoal(g, self.image_size)
            if goal.image_size != self.image_size:
                raise ControlError(f"a goal of the sequence is for {goal.image_size}x{goal.image_size} images, "
                                   f"the model's are {self.image_size}x{self.image_size}")
            if t is None:
                raise ControlError("every goal of a sequence target needs its time t_s")
            self.items.append((float(t), goal))
        if not self.items:
            raise ControlError("a sequence target needs at least one (t_s, mask)")
        self.name = name

    def schedule(self, horizon_steps: int, dt: float):
        return _sorted_unique([(frame_index(t, horizon_steps, dt), g) for t, g in self.items])

    def describe(self) -> dict:
        return {**super().describe(), "times_s": [t for t, _ in self.items],
                "kinds": [g.kind for _, g in self.items]}


def _sorted_unique(sch):
    sch = sorted(sch, key=lambda fg: fg[0])
    frames = [f for f, _ in sch]
    if len(set(frames)) != len(frames):
        raise ControlError(f"two goals fall on the same frame ({frames}): space their times by at least one step")
    return sch


# --------------------------------------------------------------------------------------------
# drawn shapes and obstacles

def read_png_mask(path, image_size: int, resize: bool = False) -> np.ndarray:
    """A drawn mask from a PNG (grey, binary, RGB or RGBA; 8 or 16 bit): dark pixels (below half
    the file's range) are the robot / obstacle; an RGBA drawing is composited onto white first (a
    transparent background is background). The file must be
    image_size x image_size unless ``resize`` (nearest-neighbour, asked for explicitly)."""
    p = Path(path)
    if not p.is_file():
        raise ControlError(f"no mask PNG at {p}")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ControlError(f"{p} could not be read as an image (is it a PNG?)")
    full = 65535.0 if img.dtype == np.uint16 else 255.0 if img.dtype == np.uint8 else None
    if full is None:
        raise ControlError(f"{p} has {img.dtype} pixels: save the mask as an 8- or 16-bit PNG")
    grey = img.astype(np.float64) / full
    if grey.ndim == 3:
        if grey.shape[2] == 4:  # composite onto white: a transparent background is background
            alpha = grey[..., 3]
            grey = grey[..., :3].mean(axis=2) * alpha + (1.0 - alpha)
        else:
            grey = grey.mean(axis=2)
    h, w = grey.shape
    if (h, w) != (image_size, image_size):
        if not resize:
            raise ControlError(f"the mask {p.name} is {w}x{h} pixels but the model's images are "
                               f"{image_size}x{image_size}: redraw it at that size or pass resize=True")
        grey = cv2.resize(grey, (image_size, image_size), interpolation=cv2.INTER_NEAREST)
    return grey < 0.5


def write_png_mask(path, mask) -> None:
    """A bool mask as an 8-bit PNG (robot black on white), written atomically."""
    from host.fileio import atomic_write_bytes

    img = np.where(np.asarray(mask, bool), 0, 255).astype(np.uint8)
    ok, png = cv2.imencode(".png", img)
    if not ok:
        raise ControlError(f"could not encode the mask for {path}")
    atomic_write_bytes(path, png.tobytes())


def _int_in(v, lo: int, hi: int, what: str) -> int:
    iv = int(round(float(v)))
    if not lo <= iv <= hi:
        raise ControlError(f"{what} = {v} is outside 0..{hi} of the image")
    return iv


def box_obstacle(image_size: int, x0, y0, x1, y1) -> np.ndarray:
    """A filled box, pixels x0..x1 and y0..y1 inclusive (u right, v down), as an obstacle mask."""
    n = int(image_size)
    a = [_int_in(v, 0, n - 1, w) for v, w in ((x0, "x0"), (y0, "y0"), (x1, "x1"), (y1, "y1"))]
    if a[2] < a[0] or a[3] < a[1]:
        raise ControlError(f"box obstacle corners ({x0}, {y0}) .. ({x1}, {y1}) need x0 <= x1 and y0 <= y1")
    m = np.zeros((n, n), bool)
    m[a[1]:a[3] + 1, a[0]:a[2] + 1] = True
    return m


def gap_obstacle(image_size: int, y, gap_x0, gap_x1, thickness) -> np.ndarray:
    """Two walls with a gap between them: a horizontal band of rows y .. y + thickness - 1, filled
    from the left edge to gap_x0 - 1 and from gap_x1 + 1 to the right edge; columns gap_x0..gap_x1
    are the free gap the (hanging) arm must pass through or stay in."""
    n = int(image_size)
    yy = _int_in(y, 0, n - 1, "y")
    g0, g1 = _int_in(gap_x0, 0, n - 1, "gap_x0"), _int_in(gap_x1, 0, n - 1, "gap_x1")
    th = int(thickness)
    if th < 1:
        raise ControlError(f"wall thickness must be >= 1 pixel, got {thickness}")
    if g1 < g0:
        raise ControlError(f"the gap needs gap_x0 <= gap_x1, got {gap_x0} .. {gap_x1}")
    m = np.zeros((n, n), bool)
    rows = slice(yy, min(n, yy + th))
    m[rows, :g0] = True
    m[rows, g1 + 1:] = True
    return m
