"""All-or-nothing pipeline runs: the stages work in a staging copy, swapped into place on success.

A run of ``tsfuzzy pipeline`` or ``make pipeline`` for the model ``<name>`` under the output root ``OUT``
(``--out``; the repository for ``make``) owns two folders, ``OUT/build/<name>/`` and
``OUT/generated/<name>/``. :class:`Staging` makes the run all or nothing:

1. it takes the lock ``OUT/build/.<name>.staging.lock`` (one pipeline per name and root at a time; a
   second one stops at once with exit 2);
2. it removes what a killed run may have left (``OUT/build/.<name>.staging/``: no live run owns it,
   since the lock is free), then copies both folders into that staging root, as
   ``.<name>.staging/build/<name>/`` and ``.<name>.staging/generated/<name>/``, every file with its
   modification time (``shutil.copy2``), so that make's incremental rebuilds decide there what they
   would have decided in place;
3. the stages run with the staging root as their working folder and the same relative paths as in
   place (``build/<name>/design.json``, ``generated/<name>``), so what they record (report.json's
   harness binary, experiment.json's ``design_file``, REPORT.md's command line) is relative to
   ``OUT`` and stays true after the swap. A relative model path is reached through a symlink in the
   staging root to its first component (``models`` → ``OUT/models``), so model.json and the
   generated C record it as typed; one that cannot be (``..``-paths) is passed absolute;
4. when every stage succeeded, :meth:`Staging.commit` swaps ``generated/<name>/`` then
   ``build/<name>/`` into place, each with one ``renameat2(RENAME_EXCHANGE)`` where the system has it
   (else two renames: the old folder aside, the new one in) and removes the staging root with the
   old folders;
5. otherwise the staging root is removed and ``OUT`` is exactly as before the run.

What is not atomic: the two folders are swapped one after the other. A run killed between the two
swaps leaves the new ``generated/<name>/`` beside the old ``build/<name>/`` (generated first, so
that make, which sees the new C newer than the old report.json, reruns the later stages); the
window is two renames long.

``python -m tsfuzzy.staging NAME [--root OUT] [--model MODEL] -- CMD ...`` runs ``CMD`` (``make``'s
stage rules) that way: ``TSFUZZY_STAGE`` (the staging root, absolute) and ``TSFUZZY_STAGE_MODEL`` (the
model path to use there) in its environment, its exit code returned; a recipe that writes its exit
code into ``TSFUZZY_STAGE/.exit-code`` (the Makefile's ``STAGE_RC``) has that code returned instead
of make's 2. Imports only the standard library (``make pipeline`` starts it before every stage).
"""
from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Sequence

from .cli import Parser
from .errors import ModelError, ToolchainError

ENV_STAGE = "TSFUZZY_STAGE"
ENV_MODEL = "TSFUZZY_STAGE_MODEL"
EXIT_FILE = ".exit-code"
#: the folders the stages write in, beside the staging root: they must not be a model path's first part
OWNED = ("build", "generated")


def staging_dir(root: str | os.PathLike, name: str) -> Path:
    """``ROOT/build/.<name>.staging``: the staging root of a pipeline run for ``name``."""
    return Path(root) / "build" / f".{name}.staging"


def lock_path(root: str | os.PathLike, name: str) -> Path:
    return Path(root) / "build" / f".{name}.staging.lock"


# --------------------------------------------------------------------------------------------------
# renames
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap the folders ``a`` and ``b`` in one system call (Linux ``renameat2``); False where the
    system or the file system cannot."""
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(a), None, str(b))


def swap_into_place(new: Path, dest: Path) -> None:
    """Put the folder ``new`` at ``dest``; the folder ``dest`` was, if any, ends at ``new``'s path (to be
    removed). ``dest`` is never missing when the exchange is available; else for one rename."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    if not (dest.exists() or dest.is_symlink()):
        os.replace(new, dest)
        return
    if _exchange(new, dest):
        return
    aside = new.with_name(new.name + ".old")
    os.replace(dest, aside)
    os.replace(new, dest)
    os.replace(aside, new)


def _copy_tree(src: Path, dst: Path) -> None:
    """``src`` copied to ``dst`` with every file's times (``shutil.copy2``); symlinks stay symlinks."""
    shutil.copytree(src, dst, symlinks=True, copy_function=shutil.copy2)
    shutil.copystat(src, dst)


def _remove(path: Path) -> None:
    """Remove a staging root: symlinks in it are unlinked, never followed."""
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.exists():
        shutil.rmtree(path)


# --------------------------------------------------------------------------------------------------
class Staging:
    """The staging root of one pipeline run (module docstring); a context manager.

    ``with Staging(out, name, model) as st:`` takes the lock and prepares ``st.dir``; run the stages
    with ``st.dir`` as the working folder and ``st.model`` as the model path, then ``st.commit()``.
    Leaving the block without ``commit()`` (a failed stage, an exception, Ctrl-C) removes ``st.dir``
    and leaves ``out`` as it was.
    """

    def __init__(self, root: str | os.PathLike, name: str, model: str | os.PathLike | None = None):
        self.root = Path(root)
        self.name = name
        self.model_given = None if model is None else str(model)
        self.dir = staging_dir(self.root, name)
        self.lock = lock_path(self.root, name)
        self.targets = {"generated": self.root / "generated" / name, "build": self.root / "build" / name}
        self.model: str | None = None
        self.committed = False
        self._fd: int | None = None
        self._made_build = False

    # the lock ---------------------------------------------------------------------------------------
    def _acquire(self) -> None:
        build = self.root / "build"
        self._made_build = not build.exists()
        try:
            build.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ModelError(f"cannot create the build folder ({exc.strerror}); give an --out folder you "
                             "can write to", where=str(build)) from None
        for _ in range(10):
            fd = os.open(self.lock, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise ModelError(f"another pipeline for {self.name!r} is running into {self.root} (it holds this "
                                 "lock); wait for it to finish, or give this run another --out",
                                 where=str(self.lock)) from None
            try:
                same = os.stat(self.lock).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:  # its owner removed it as we opened it: take the new one
                same = False
            if same:
                self._fd = fd
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
                return
            os.close(fd)
        raise ModelError("the lock file keeps being replaced; is another pipeline starting and stopping?",
                         where=str(self.lock))

    def _release(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.lock)  # while still held: a run that opened it before retries on the new one
        os.close(self._fd)
        self._fd = None
        if self._made_build:
            with contextlib.suppress(OSError):
                (self.root / "build").rmdir()  # only when empty: a first run that failed leaves nothing

    # preparing ----------------------------------------------------------------------------------------
    def _model_path(self) -> str | None:
        """The model path the stages get in the staging root (module docstring, 3.)."""
        if self.model_given is None:
            return None
        path = Path(self.model_given)
        if path.is_absolute():
            return str(path)
        parts = Path(os.path.normpath(path)).parts
        if parts[0] in ("..", ".") or parts[0] in OWNED or parts[0].startswith(".") or not Path(parts[0]).exists():
            return str(path.resolve())
        link = self.dir / parts[0]
        if not (link.exists() or link.is_symlink()):
            os.symlink(Path(parts[0]).resolve(), link)
        return self.model_given

    def __enter__(self) -> "Staging":
        for kind, dest in self.targets.items():
            if dest.exists() and not dest.is_dir():
                raise ModelError(f"exists and is not a folder: the pipeline writes its {kind} folder here; move "
                                 "the file away", where=str(dest))
        self._acquire()
        try:
            _remove(self.dir)  # a killed run's: the lock was free, so nobody works in it
            _remove(self.dir.with_name(self.dir.name + ".old"))
            self.dir.mkdir()
            for kind, dest in self.targets.items():
                if dest.is_dir():
                    (self.dir / kind).mkdir()
                    _copy_tree(dest, self.dir / kind / self.name)
            self.model = self._model_path()
        except OSError as exc:
            self._cleanup()
            raise ModelError(f"cannot prepare the staging folder {self.dir}: {exc}; check the free space and "
                             "permissions of the output folder", where=str(self.root / "build")) from None
        except BaseException:
            self._cleanup()
            raise
        return self

    def staged(self, kind: str) -> Path:
        """The staging copy of ``build`` or ``generated``: ``<dir>/<kind>/<name>``."""
        return self.dir / kind / self.name

    def commit(self) -> None:
        """Swap the staged folders into place (``generated`` first), then remove the old ones."""
        for kind, dest in self.targets.items():
            new = self.staged(kind)
            if new.is_dir():
                swap_into_place(new, dest)
        self.committed = True

    def _cleanup(self) -> None:
        try:
            _remove(self.dir)
        finally:
            self._release()

    def __exit__(self, *exc) -> None:
        self._cleanup()


# --------------------------------------------------------------------------------------------------
def terminate(signum, frame):  # SIGTERM: unwind like Ctrl-C, so the staging root is removed
    raise KeyboardInterrupt


def run_staged(name: str, cmd: Sequence[str], *, root: str | os.PathLike = ".",
               model: str | None = None) -> int:
    """Run ``cmd`` in a :class:`Staging` of ``name`` (module docstring); its exit code, or the one a
    recipe wrote into ``.exit-code``."""
    if not cmd:
        raise ModelError("no command to run: give it after --, as in `python -m tsfuzzy.staging NAME -- make "
                         "staged-pipeline`", where="command line")
    with Staging(root, name, model) as st:
        env = {**os.environ, ENV_STAGE: str(st.dir.resolve())}
        if st.model is not None:
            env[ENV_MODEL] = st.model
        try:
            code = subprocess.call(list(cmd), env=env)
        except OSError as exc:
            raise ModelError(f"cannot run {cmd[0]!r}: {exc.strerror}; check that it is installed and on PATH",
                         where="command line") from None
        if code == 0:
            st.commit()
            print(f"pipeline: {st.targets['build']}/ and {st.targets['generated']}/ replaced by this run's "
                  f"(staged in {st.dir}/)", flush=True)
            return 0
        with contextlib.suppress(OSError, ValueError):
            code = int((st.dir / EXIT_FILE).read_text().strip())
        print(f"pipeline: a stage failed (exit {code}); {st.targets['build']}/ and {st.targets['generated']}/ "
              "are as they were before this run", file=sys.stderr, flush=True)
        return code


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    cmd: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, cmd = argv[:i], argv[i + 1:]
    signal.signal(signal.SIGTERM, terminate)
    try:
        ap = Parser(prog="python -m tsfuzzy.staging",
                    description="Run CMD with OUT/build/NAME and OUT/generated/NAME staged: replaced only when "
                                "CMD succeeds.")
        ap.add_argument("name", help="the model's name (its file's stem)")
        ap.add_argument("--root", default=".", help="the output root OUT (default: the current folder)")
        ap.add_argument("--model", help="the model file, as the stages are given it")
        args = ap.parse_args(argv)
        return run_staged(args.name, cmd, root=args.root, model=args.model)
    except ToolchainError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("pipeline: interrupted; the build and generated folders are as they were before this run",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
