"""A run's folder: claimed empty for one run before the run writes anything.

``claim_run_dir`` refuses a folder that already holds files (an earlier run's, or anything
else) before the run writes anything, unless ``force``, which first deletes the old contents of
an earlier run's folder, so the files of two runs never mix. What the run then writes in it is
``encircle_world.run_files``.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from encircle_world.run_files import RunFolderError

PROBE_BYTES = 64 * 1024  # about what a run writes before its first step


def claim_run_dir(run_dir: Path, force: bool = False) -> Path:
    """Make ``run_dir`` an empty, writable folder for a new run, or raise ``RunFolderError``.

    Refused: a path that is not a folder, a folder that cannot be written, and (unless
    ``force``) a folder with anything in it. ``force`` empties an earlier run's folder (one
    holding ``scenario.yaml``) first; any other non-empty folder is refused even then, so a
    mistyped ``--out`` never deletes what is not a run.
    """
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise RunFolderError(f"--out {run_dir}: exists and is not a folder")
    entries = sorted(run_dir.iterdir()) if run_dir.is_dir() else []
    if entries and not force:
        raise RunFolderError(f"--out {run_dir}: already holds {len(entries)} entries (an earlier run?); "
                             "name a new or empty folder, or add --force to replace its contents")
    if entries and not (run_dir / "scenario.yaml").is_file():
        raise RunFolderError(f"--out {run_dir}: holds files but no scenario.yaml, so it is not a run folder; "
                             "--force only replaces a run folder")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        # Root passes every permission check, so probe: a read-only mount or folder, or a disk
        # too full for the first files, fails here.
        with tempfile.NamedTemporaryFile(dir=run_dir, prefix=".probe-") as probe:
            probe.write(bytes(PROBE_BYTES))
            probe.flush()
    except OSError as err:
        raise RunFolderError(f"--out {run_dir}: cannot be written ({err.strerror or err})") from None
    for entry in entries:
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
    return run_dir
