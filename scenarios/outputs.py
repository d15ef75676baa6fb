"""Where the command line writes, checked before any work, written without half-files.

Rules every ``pedmpc`` command follows:

- **One root.** A command's default output goes under ``out/<command>/`` (relative to the
  current directory): ``out/demo/``, ``out/predict/``, ``out/evaluate/``, ``out/sweep/`` ...
- **Checked first.** :func:`prepare_output_dir` and :func:`prepare_output_file` run before the
  command does any work: a path through a file, an existing file where a folder is wanted, a
  folder that cannot be created or written raise :class:`OutputError` naming the option.
- **Never replaced silently.** When the target already holds files the command would write,
  an explicitly given ``--out`` is refused unless ``--overwrite`` is passed; the *default*
  folder moves on to a fresh numbered sibling (``out/demo``, ``out/demo-2``, ``out/demo-3``,
  ...) and the command prints where it wrote.
- **No half-written files.** :func:`atomic_path` yields a temporary name in the target's
  folder (same suffix, so writers that pick the format from it still work) and renames it onto
  the target only when the write finished; :func:`atomic_write_text` is the text shortcut.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from prediction.errors import PedmpcError

OUT_ROOT = Path("out")
"""Root of every command's default output folder, relative to the working directory."""

MAX_NUMBERED_FOLDERS = 10_000


class OutputError(PedmpcError, OSError):
    """An output path cannot be used (names the option, the path and why)."""


def default_output_dir(command: str) -> Path:
    """The documented default output folder of ``command``: ``out/<command>``."""
    return OUT_ROOT / command


def _check_ancestors(path: Path, option: str) -> None:
    """Every existing ancestor of ``path`` must be a folder."""
    for parent in reversed(path.absolute().parents):
        if parent.exists() and not parent.is_dir():
            raise OutputError(f"{option} {path}: '{parent}' is a file, not a folder")


def _make_writable_dir(path: Path, option: str) -> None:
    """Create ``path`` (with parents) and prove it is writable with a throw-away file."""
    if path.exists() and not path.is_dir():
        raise OutputError(f"{option} {path}: is a file; give a folder")
    _check_ancestors(path, option)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".pedmpc-probe-"):
            pass
    except OSError as exc:
        raise OutputError(f"{option} {path}: cannot write there ({exc.strerror or exc})") from None


def _taken(folder: Path, names: Iterable[str]) -> list[str]:
    return sorted(n for n in names if (folder / n).exists())


def prepare_output_dir(
    given: str | Path | None,
    command: str,
    names: Iterable[str],
    *,
    overwrite: bool = False,
    option: str = "--out",
) -> Path:
    """The folder a command will write ``names`` into, created and checked for writing.

    Parameters
    ----------
    given : str, Path or None
        The user's ``--out``; None means the default ``out/<command>``.
    command : str
        The command's name (the default folder's name).
    names : iterable of str
        File names (relative to the folder) the command will write.
    overwrite : bool
        Allow replacing existing files of ``names`` in an explicitly given folder.
    option : str
        The option's name, for messages.

    Returns
    -------
    Path
        An existing, writable folder.

    Raises
    ------
    OutputError
        The path goes through a file, is a file, cannot be created or written, or (explicit
        ``--out`` without ``overwrite``) already holds some of ``names``.
    """
    names = list(names)
    if given is not None:
        folder = Path(given)
        _make_writable_dir(folder, option)
        taken = _taken(folder, names)
        if taken and not overwrite:
            raise OutputError(
                f"{option} {folder}: already holds {', '.join(taken)}; pass "
                f"--overwrite to replace them or choose another folder"
            )
        return folder
    base = default_output_dir(command)
    for k in range(1, MAX_NUMBERED_FOLDERS + 1):
        folder = base if k == 1 else base.with_name(f"{base.name}-{k}")
        if folder.exists() and folder.is_dir() and _taken(folder, names) and not overwrite:
            continue
        _make_writable_dir(folder, option)
        return folder
    raise OutputError(
        f"{option}: {MAX_NUMBERED_FOLDERS} numbered folders {base}-N exist; clean up out/ or pass --out"
    )


def prepare_output_file(
    given: str | Path | None,
    command: str,
    default_name: str,
    *,
    overwrite: bool = False,
    option: str = "--out",
    suffixes: tuple[str, ...] = (),
) -> Path:
    """The file a command will write, its folder created and checked for writing.

    ``given`` None writes ``default_name`` in the default folder (a fresh numbered one when it
    is taken, see the module docstring). An explicit path that exists is refused without
    ``overwrite``; ``suffixes`` (e.g. ``(".png", ".pdf", ".svg")``) restrict the file type.
    """
    if given is None:
        return prepare_output_dir(None, command, [default_name], option=option) / default_name
    path = Path(given)
    if suffixes and path.suffix.lower() not in suffixes:
        raise OutputError(f"{option} {path}: the file must end in one of {', '.join(suffixes)}")
    if path.is_dir():
        raise OutputError(f"{option} {path}: is a folder; give a file name")
    if path.exists() and not overwrite:
        raise OutputError(f"{option} {path}: exists; pass --overwrite to replace it")
    _check_ancestors(path, option)
    _make_writable_dir(path.parent if str(path.parent) else Path("."), option)
    return path


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """A temporary path beside ``target``, renamed onto it when the block finishes cleanly.

    The temporary name keeps the target's suffix (``.pedmpc-tmp-XXXX.png``), so writers that
    choose a format from the suffix work unchanged. On an exception (including Ctrl-C) the
    temporary file is removed and ``target`` is left as it was.
    """
    target = Path(target)
    fd, tmp_name = tempfile.mkstemp(
        dir=target.parent if str(target.parent) else ".",
        prefix=f".{target.stem}.pedmpc-tmp-",
        suffix=target.suffix,
    )
    os.close(fd)
    tmp = Path(tmp_name)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a result file gets the usual mode
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_text(target: str | Path, text: str) -> Path:
    """Write ``text`` to ``target`` through a temporary file and a rename."""
    with atomic_path(target) as tmp:
        tmp.write_text(text)
    return Path(target)
