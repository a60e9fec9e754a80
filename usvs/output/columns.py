"""Rows of a Rerun recording sent as columns (`rr.RecordingStream.send_columns`): many rows of one entity in one call.

Logging a row through `rr.log` costs 40–180 µs (most of it argument conversion); a column send of n rows costs
about one `rr.log` and a few µs per row, whatever n. The functions here take whole columns as numpy arrays on the
``sim_time`` timeline (integer nanoseconds, `nanos`) and send them; `ColumnBuffer` keeps rows that come one at a
time (a pose, a line strip) until they are sent. Conversions match Rerun's own (float32 values, column-major
matrices), so a row sent here reads back as the same row logged with `rr.log`.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache

import numpy as np
import pyarrow as pa
import rerun as rr

from usvs.output.interrupts import uninterrupted

TIMELINE = "sim_time"

#: kind → (archetype, its field, the shape of its empty batch)
BATCH_KINDS = {
    "strips3": (rr.LineStrips3D, "strips", (0, 0, 3)),
    "strips2": (rr.LineStrips2D, "strips", (0, 0, 2)),
    "points2": (rr.Points2D, "positions", (0, 2)),
}

#: Rerun's Arrow types of a batch of 3D and 2D line strips (list of fixed-size lists of float32).
_STRIP_ARROW_TYPES = {
    "strips3": rr.components.LineStrip3DBatch([np.zeros((2, 3), np.float32)]).as_arrow_array().type,
    "strips2": rr.components.LineStrip2DBatch([np.zeros((2, 2), np.float32)]).as_arrow_array().type,
}
_MAT3X3_ARROW_TYPE = rr.components.TransformMat3x3Batch._ARROW_DATATYPE
_IMAGE_BUFFER_ARROW_TYPE = rr.components.ImageBufferBatch._ARROW_DATATYPE


def nanos(t: float) -> int:
    """Seconds → integer nanoseconds, rounded as `rr.set_time` rounds."""
    return round(1e9 * float(t))


def nanos_array(t: Sequence[float]) -> np.ndarray:
    """(n,) int64 nanoseconds of n times in seconds, each as `nanos` rounds it (to nearest, ties to even)."""
    return np.rint(1e9 * np.asarray(t, float)).astype(np.int64)


def time_column(times: Sequence[int] | np.ndarray) -> rr.TimeColumn:
    """The ``sim_time`` index of a column send from integer nanoseconds."""
    return rr.TimeColumn(TIMELINE, duration=np.asarray(times, np.int64).astype("timedelta64[ns]"))


def strips_arrow(strips: Sequence[np.ndarray], kind: str) -> pa.ListArray:
    """Line strips (each (n_i, d), d = 3 for ``strips3`` or 2 for ``strips2``) as one Arrow array of Rerun's line
    strip type, in float32: the array Rerun itself builds, strip by strip in Python (~50 µs a strip), at once."""
    points = np.concatenate([np.asarray(s, np.float32) for s in strips])
    offsets = np.zeros(len(strips) + 1, np.int32)
    np.cumsum([len(s) for s in strips], out=offsets[1:])
    return _strips_from_points(points, offsets, kind)


def _strips_from_points(points: np.ndarray, offsets: np.ndarray, kind: str) -> pa.ListArray:
    """Strip k = points[offsets[k]:offsets[k + 1]] of flat float32 `points` (d per point), as Rerun's Arrow type."""
    arrow_type = _STRIP_ARROW_TYPES[kind]
    flat = pa.array(np.ascontiguousarray(points, np.float32).reshape(-1))  # typed by numpy: pa.float32() is slower
    inner = pa.FixedSizeListArray.from_arrays(flat, type=arrow_type.value_type)
    return pa.ListArray.from_arrays(pa.array(offsets), inner, type=arrow_type)


def closed_contour_strips(contours: Sequence[np.ndarray], scale: float = 1.0) -> tuple[pa.ListArray, pa.ListArray]:
    """Closed polygons (each (N_i, 2), N_i ≥ 1) as line strips of N_i + 1 points (the first point repeated), in
    float32: in the image plane times `scale` (``strips2``, as ``float32(c) · float32(scale)``) and in 3D at z = 0
    (``strips3``, unscaled). The same floats as building each strip alone, at once."""
    lengths = np.fromiter((len(c) for c in contours), np.int64, len(contours))
    flat = np.concatenate(contours).astype(np.float32)  # (ΣN, 2)
    offsets = np.zeros(len(contours) + 1, np.int64)
    np.cumsum(lengths + 1, out=offsets[1:])
    strip = np.repeat(np.arange(len(contours)), lengths + 1)  # the strip of each point of the closed strips
    source = np.arange(offsets[-1]) - strip  # point j of strip k is flat[j − k] ...
    source[offsets[1:] - 1] = offsets[:-1] - np.arange(len(contours))  # ... and its closing point its first
    closed = flat[source]
    in_3d = np.zeros((len(closed), 3), np.float32)
    in_3d[:, :2] = closed
    offsets = offsets.astype(np.int32)
    in_image = _strips_from_points(closed * np.float32(scale), offsets, "strips2")
    return in_image, _strips_from_points(in_3d, offsets, "strips3")


def mat3x3_arrow(rotations: np.ndarray) -> pa.FixedSizeListArray:
    """(n, 3, 3) matrices as Rerun's Mat3x3 column (float32, column-major), as `rr.Transform3D(mat3x3=...)` has it."""
    flat = np.ascontiguousarray(np.asarray(rotations, np.float32).transpose(0, 2, 1)).reshape(-1)
    return pa.FixedSizeListArray.from_arrays(flat, type=_MAT3X3_ARROW_TYPE)


def send_scalars(rec: rr.RecordingStream, entity: str, times: np.ndarray, values: np.ndarray,
                 index: rr.TimeColumn | None = None) -> None:
    """Rows of scalars at `times` (n,): values (n,) or (n, k) (k series on the entity). A row with a non-finite
    value is not sent (a gap in the plot). index: `time_column` of `times` when the caller has it already."""
    values = np.asarray(values, float).reshape(len(times), -1)
    finite = np.isfinite(values).all(axis=1)
    if finite.all():
        index = index if index is not None else time_column(times)
        rec.send_columns(entity, indexes=[index], columns=rr.Scalars.columns(scalars=values))
    elif finite.any():
        rec.send_columns(entity, indexes=[time_column(np.asarray(times)[finite])],
                         columns=rr.Scalars.columns(scalars=values[finite]))


def send_batches(rec: rr.RecordingStream, entity: str, times: np.ndarray, kind: str,
                 rows: Sequence[np.ndarray | None], values: np.ndarray | pa.Array | None = None) -> None:
    """One row per time, each holding one line strip or point (`BATCH_KINDS`), or nothing for a None row.

    values: the rows that are not None, already in the archetype's form (an Arrow array of strips, an (m, 2) array
    of points), or None to build them from `rows`."""
    archetype, field, empty_shape = BATCH_KINDS[kind]
    items = [r for r in rows if r is not None]
    if not items:
        values = np.zeros(empty_shape, np.float32)
    elif values is None:
        values = np.asarray(items, np.float32) if kind == "points2" else strips_arrow(items, kind)
    columns = archetype.columns(**{field: values}).partition([0 if r is None else 1 for r in rows])
    rec.send_columns(entity, indexes=[time_column(times)], columns=columns)


def send_grey_images(rec: rr.RecordingStream, entity: str, times: np.ndarray, images: Sequence[np.ndarray]) -> None:
    """Greyscale images (each (H, W), any size and pixel type) at `times`, one row each with the buffer and format
    `rr.Image(image, color_model="L")` gives it, in one send (~30 µs an image of 180 × 210 instead of ~300 µs)."""
    sizes = np.fromiter((image.nbytes for image in images), np.int64, len(images))
    offsets = np.zeros(len(images) + 1, np.int64)
    np.cumsum(sizes, out=offsets[1:])
    if offsets[-1] >= 2**31:
        raise ValueError(f"{offsets[-1]} bytes of images in one send: more than an Arrow list holds")
    pixels = np.concatenate([np.ascontiguousarray(image).reshape(-1).view(np.uint8) for image in images])
    buffer = pa.ListArray.from_arrays(pa.array(offsets.astype(np.int32)), pa.array(pixels),
                                      type=_IMAGE_BUFFER_ARROW_TYPE)
    formats = pa.concat_arrays([_grey_format(image.shape, image.dtype.str) for image in images])
    rec.send_columns(entity, indexes=[time_column(times)], columns=rr.Image.columns(buffer=buffer, format=formats))


@cache
def _grey_format(shape: tuple[int, ...], dtype: str) -> pa.Array:
    """Rerun's image format (one row) of a greyscale image of this shape and numpy type string."""
    return rr.Image(np.zeros(shape, np.dtype(dtype)), color_model="L").format.as_arrow_array()


class ColumnBuffer:
    """Rows that come one at a time, at times t (integer nanoseconds of sim_time), sent with `rr.send_columns` in
    one call per entity: poses and single line strips or points (a None batch row is an empty row: nothing drawn).
    Appending costs ~1 µs; values are kept as given and converted once per send."""

    def __init__(self) -> None:
        self._poses: dict[str, tuple[list[int], list[np.ndarray], list[np.ndarray]]] = {}
        self._batches: dict[str, tuple[str, list[int], list[np.ndarray | None]]] = {}

    def pose(self, entity: str, t: int, translation, rotation) -> None:
        """One pose row: translation (3,) and rotation (3, 3) (copied)."""
        times, trans, rots = self._poses.setdefault(entity, ([], [], []))
        times.append(t)
        trans.append(np.array(translation, float))
        rots.append(np.array(rotation, float))

    def batch(self, entity: str, t: int, kind: str, item: np.ndarray | None) -> None:
        """One row holding one line strip or point (`BATCH_KINDS`), or nothing when None; kept, not copied."""
        _, times, rows = self._batches.setdefault(entity, (kind, [], []))
        times.append(t)
        rows.append(item)

    def send(self, rec: rr.RecordingStream) -> None:
        """Send every buffered row and empty the buffer, whole: a signal arriving meanwhile is raised after it
        (sent half and kept, the rows would be sent again on close)."""
        with uninterrupted():
            for entity, (times, trans, rots) in self._poses.items():
                rec.send_columns(entity, indexes=[time_column(times)], columns=rr.Transform3D.columns(
                    translation=np.asarray(trans), mat3x3=mat3x3_arrow(np.asarray(rots))))
            for entity, (kind, times, rows) in self._batches.items():
                send_batches(rec, entity, np.asarray(times, np.int64), kind, rows)
            self._poses.clear()
            self._batches.clear()
