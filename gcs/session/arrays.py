"""The arrays of a trial folder read back: each .npz read bounded (`gcs.session.files.read_npz`)
and checked against its layout (`gcs.session.layout`): the arrays a reader needs are there,
of numbers, with the shapes that go together. An error is a SessionFormatError naming the file
and the array."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from gcs.session.errors import SessionFormatError
from gcs.session.files import read_npz

# name -> {array: (dims, required)}; a dim is a symbol shared within the file or an int
_LAYOUTS: dict[str, dict[str, tuple[tuple[str | int, ...], bool]]] = {
    "ilc": {
        "t_u": (("N",), True), "t_y": (("N",), True), "U": (("N", "nu"), True),
        "Y": (("N", "ny"), False), "E": (("N", "ny"), False),
        "y_desired": (("N", "ny"), False), "D_hat": (("N", "ny"), False),
        "window_mask": (("N",), False), "U_next": (("N", "nu"), False),
    },
    "mocap": {
        "t": (("M",), True), "pos": (("M", 3), True), "q": (("M", 4), True),
        "t_source": (("M",), True),
    },
    "setpoints": {"t": (("K",), True), "pos": (("K", 3), True), "vel": (("K", 3), True)},
    "learner_state": {"iteration": ((), False)},
}  # fmt: skip
_TIMES = {"ilc": ("t_u", "t_y"), "mocap": ("t",), "setpoints": ("t",)}
_TEXT = {"learner_state": ("algorithm",)}  # the only arrays of text
_NUMBERS = "biuf"  # bool, integers, floats


def load_npz(path: Path, name: str, names: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """The arrays of the trial file ``path`` (``name``: ``ilc``, ``mocap``, ``setpoints``,
    ``learner_state``, ``start``; only ``names`` when given), read bounded and checked
    against the file's layout (:func:`check_layout`)."""
    arrays = read_npz(path, names)
    check_layout(path, name, arrays, partial=names is not None)
    return arrays


def check_layout(
    path: Path, name: str, arrays: dict[str, np.ndarray], partial: bool = False
) -> None:
    """SessionFormatError naming ``path`` and the array unless ``arrays`` follow the layout
    of ``name``: its required arrays present (unless ``partial``), every array of numbers
    (the learner's ``algorithm`` excepted), each with the dimensions it shares with the others
    (``U`` and ``Y`` have the N samples of ``t_u``, ...), the time arrays finite and
    ``iteration`` an integer."""
    for key, a in arrays.items():
        if a.dtype.kind not in _NUMBERS and key not in _TEXT.get(name, ()):
            raise SessionFormatError(f"{path}: array {key}: dtype {a.dtype.str} is not a number",
                                     path=path, field=key)  # fmt: skip
    layout = _LAYOUTS.get(name, {})
    sizes: dict[str, int] = {}
    for key, (dims, required) in layout.items():
        if key not in arrays:
            if required and not partial:
                raise SessionFormatError(f"{path}: array {key}: missing", path=path, field=key)
            continue
        a = arrays[key]
        if a.ndim != len(dims):
            raise SessionFormatError(
                f"{path}: array {key}: shape {a.shape}, expected {len(dims)} dimension(s)",
                path=path, field=key,
            )  # fmt: skip
        for d, n in zip(dims, a.shape, strict=True):
            want = d if isinstance(d, int) else sizes.setdefault(d, n)
            if n != want:
                raise SessionFormatError(
                    f"{path}: array {key}: shape {a.shape} does not fit the other arrays "
                    f"({d} = {want})", path=path, field=key,
                )  # fmt: skip
    for key in _TIMES.get(name, ()):
        if key in arrays and not np.all(np.isfinite(arrays[key])):
            raise SessionFormatError(f"{path}: array {key}: times must be finite", path=path,
                                     field=key)  # fmt: skip
    it = arrays.get("iteration") if name == "learner_state" else None
    if it is not None and (it.dtype.kind not in "iu" or int(it) < 0):
        raise SessionFormatError(f"{path}: array iteration: not an integer >= 0", path=path,
                                 field="iteration")  # fmt: skip
