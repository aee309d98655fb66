"""Output folders as one result: a command writes into a temporary folder beside its
target and moves the files into place when it finishes, so the target holds one whole
run or none. A manifest in the target names the files this tool wrote; a later run
replaces only those, never a user's own files."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

__all__ = ["MANIFEST", "OutputFolder", "check_output_file", "check_output_folder", "written_by_us"]

MANIFEST = ".broccoli-jax-files.json"


def _umask_dir_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o777 & ~mask


def written_by_us(folder) -> set[str]:
    """Names of the entries of ``folder`` its manifest says this tool wrote."""
    path = Path(folder) / MANIFEST
    try:
        return set(json.loads(path.read_text())["files"])
    except (OSError, ValueError, KeyError, TypeError):
        return set()


def _writable_ancestor(path: Path) -> Path:
    p = path
    while not p.exists():
        p = p.parent
    return p


def check_output_file(path, *, flag: str = "--out", example: str = "out") -> None:
    """Raises, before any work starts, when ``path`` cannot take an output file: it is
    a folder (``example`` names a file to suggest in it), or the folder it would be
    written in is not writable. ``flag`` names the option in messages."""
    out = Path(path)
    if out.is_dir():
        raise IsADirectoryError(f"{out}: a folder; {flag} names a file (e.g. {out / example})")
    base = _writable_ancestor(out.parent if str(out.parent) else Path("."))
    if not os.access(base, os.W_OK | os.X_OK):
        raise PermissionError(f"{base}: not writable; choose another {flag}")


def check_output_folder(out, *, overwrite: bool = False, replace_own: bool = True,
                        flag: str | None = "--overwrite") -> None:
    """Raises, before any work starts, when ``out`` cannot take a run's outputs: it is
    a file, it (or the folder it would be made in) is not writable, or it holds files
    this tool did not write and ``overwrite`` is off. An earlier run's own files are
    replaced when ``replace_own`` (else they too need ``overwrite``). ``flag`` names the
    option in messages (None: the command has none)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out}: exists and is not a folder")
    base = _writable_ancestor(out)
    if not os.access(base, os.W_OK | os.X_OK):
        raise PermissionError(f"{base}: not writable; choose another output folder")
    if not out.is_dir():
        return
    present = {p.name for p in out.iterdir()} - {MANIFEST}
    ours = written_by_us(out) & present
    foreign = present - ours
    if foreign and not overwrite:
        shown = ", ".join(sorted(foreign)[:5]) + (" ..." if len(foreign) > 5 else "")
        how = "" if flag is None else f", or pass {flag} to write beside them (they are kept)"
        raise FileExistsError(f"{out}: exists and is not empty: it holds {len(foreign)} "
                              f"file(s) this tool did not write ({shown}); choose another "
                              f"folder{how}")
    if ours and not replace_own and not overwrite:
        raise FileExistsError(f"{out}: exists and is not empty: it holds an earlier run "
                              f"({len(ours)} files); pass {flag} to replace it")


class OutputFolder:
    # The temporary folders of the runs in progress, for an interrupt that cannot wait
    # for Python to unwind (``cli``'s watchdog removes them before it exits).
    in_progress: set[Path] = set()

    """``with OutputFolder(out) as tmp:`` write the run's files into ``tmp``; on success
    they move into ``out`` (made with the user's umask), replacing the files an earlier
    run of this tool wrote there and keeping every other file; on any error or
    interrupt ``tmp`` is removed and ``out`` is as it was. Afterwards ``replaced``
    lists the earlier run's files that were replaced or removed."""

    def __init__(self, out, *, overwrite: bool = False, replace_own: bool = True,
                 flag: str | None = "--overwrite"):
        self.out = Path(out)
        self.overwrite, self.replace_own, self.flag = overwrite, replace_own, flag
        self.replaced: list[str] = []
        self._tmp: Path | None = None

    def __enter__(self) -> Path:
        check_output_folder(self.out, overwrite=self.overwrite, replace_own=self.replace_own,
                            flag=self.flag)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.partial-",
                                          dir=self.out.parent))
        OutputFolder.in_progress.add(self._tmp)
        return self._tmp

    def __exit__(self, exc_type, exc, tb):
        tmp = self._tmp
        OutputFolder.in_progress.discard(tmp)
        if exc_type is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            return False
        try:
            self._commit(tmp)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return False

    def _commit(self, tmp: Path) -> None:
        new = sorted(p.name for p in tmp.iterdir())
        os.chmod(tmp, _umask_dir_mode())  # mkdtemp makes folders private (0700)
        if not self.out.exists():
            (tmp / MANIFEST).write_text(json.dumps({"files": new}, indent=1))
            os.replace(tmp, self.out)
            return
        present = {p.name for p in self.out.iterdir()} - {MANIFEST}
        ours = written_by_us(self.out) & present
        clash = sorted((present - ours) & set(new))
        if clash:
            raise FileExistsError(f"{self.out / clash[0]}: not written by this tool; not "
                                  f"replaced (nothing of this run was moved in; move it "
                                  f"away or choose another folder)")
        for name in sorted(ours):
            p = self.out / name
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
        self.replaced = sorted(ours)
        for name in new:
            os.replace(tmp / name, self.out / name)
        (self.out / MANIFEST).write_text(json.dumps({"files": new}, indent=1))
        tmp.rmdir()
