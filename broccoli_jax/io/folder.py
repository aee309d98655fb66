"""Folders of frames: list them in order, read them, report and skip the bad ones."""

from __future__ import annotations

import fnmatch
import re
import warnings
from collections.abc import Iterator
from pathlib import Path, PurePath

from broccoli_jax.io.pcd import PCDError, read_pcd
from broccoli_jax.types import Cloud

__all__ = ["list_frames", "iter_frames", "list_inputs", "iter_inputs", "FrameWarning"]


class FrameWarning(UserWarning):
    """A frame in a folder was skipped because it could not be read."""


def _natural_key(path: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def list_frames(folder, *, pattern: str = "*.pcd", topic: str | None = None) -> list[Path]:
    """The frame files in ``folder``, in natural order (frame2 before frame10); the
    pattern's case is ignored (``*.pcd`` finds ``FRAME.PCD`` too). For a ROS bag, the
    names ``frame_{index:06d}`` of its ``topic``'s messages (``io.bag``).

    Raises FileNotFoundError (naming the folder) when it is missing, not a folder,
    or holds no file matching ``pattern``.
    """
    folder = Path(folder)
    from broccoli_jax.io.bag import is_bag

    if is_bag(folder):  # a ROS bag: its frames' names, frame_{index:06d}
        from broccoli_jax.io.bag import frame_topic

        _, n = frame_topic(folder, topic)
        return [PurePath(f"frame_{i:06d}") for i in range(n)]
    if not folder.exists():
        raise FileNotFoundError(f"{folder}: no such folder")
    if not folder.is_dir():
        raise NotADirectoryError(f"{folder}: not a folder of frames")
    frames = sorted((p for p in folder.iterdir()
                     if p.is_file() and fnmatch.fnmatch(p.name.lower(), pattern.lower())),
                    key=_natural_key)
    if not frames:
        raise FileNotFoundError(f"{folder}: no frames matching {pattern!r}")
    return frames


def iter_frames(folder, *, pattern: str = "*.pcd", errors: list | None = None,
                on_error=None, **read_kw) -> Iterator[tuple[Path, Cloud]]:
    """Yields ``(path, cloud)`` for each readable frame in ``folder``.

    A frame that cannot be read is reported (with a FrameWarning, or by calling
    ``on_error(err)`` when given), appended to ``errors`` (as the PCDError) when a list
    is given, and skipped. A ROS bag yields ``(PurePath("frame_{index:06d}"), cloud)``
    for its ``topic`` (``read_kw``), one message at a time.
    """
    from broccoli_jax.io.bag import is_bag

    if is_bag(folder):
        from broccoli_jax.io.bag import iter_bag

        for f in iter_bag(folder, read_kw.pop("topic", None), errors=errors, on_error=on_error):
            yield PurePath(f.name), f.cloud
        return
    yield from _read_each(list_frames(folder, pattern=pattern), errors, on_error, read_kw)


def _read_each(paths, errors, on_error, read_kw):
    for path in paths:
        try:
            cloud = read_pcd(path, **read_kw)
        except PCDError as err:
            report_skipped(err, errors, on_error)
            continue
        yield path, cloud


def report_skipped(err, errors: list | None, on_error) -> None:
    """A frame that cannot be read: a FrameWarning, or ``on_error(err)`` when given, and
    ``err`` appended to ``errors`` when it is a list."""
    if on_error is None:
        warnings.warn(f"skipping {err}", FrameWarning, stacklevel=4)
    else:
        on_error(err)
    if errors is not None:
        errors.append(err)


def list_inputs(inputs, *, pattern: str = "*.pcd") -> list[Path]:
    """PCD files named directly, and the frames of named folders, in the order given
    (each folder's frames in natural order).

    Raises FileNotFoundError naming the first input that is neither a file nor a
    folder of frames.
    """
    if isinstance(inputs, (str, Path)):
        inputs = [inputs]
    paths: list[Path] = []
    for item in inputs:
        item = Path(item)
        if item.is_dir():
            paths.extend(list_frames(item, pattern=pattern))
        elif item.is_file():
            paths.append(item)
        else:
            raise FileNotFoundError(f"{item}: no such file or folder")
    if not paths:
        raise FileNotFoundError("no input frames")
    return paths


def iter_inputs(inputs, *, pattern: str = "*.pcd", errors: list | None = None,
                on_error=None, **read_kw) -> Iterator[tuple[Path, Cloud]]:
    """As ``iter_frames``, over files and folders (see ``list_inputs``): an unreadable
    frame is reported (FrameWarning or ``on_error``), appended to ``errors`` and skipped."""
    yield from _read_each(list_inputs(inputs, pattern=pattern), errors, on_error, read_kw)
