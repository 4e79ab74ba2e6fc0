"""Reproducible FMU archives, and rewriting the model description inside an FMU.

An FMU is a zip archive. `zipfile` writes each file's modification time and permissions, and
pythonfmu adds files in file-system order, so two builds of the same model differ byte for byte.
`write_reproducible_zip` fixes all of that: sorted entries, one fixed timestamp, fixed
permissions, deflate at a fixed level. The same folder content then gives the same FMU bytes
(with the same zlib; a different zlib version may compress differently).

`rewrite_model_description` replaces the modelDescription.xml that pythonfmu wrote by the
complete one of `model_description.complete`. pythonfmu's binary does not read
modelDescription.xml and ignores the GUID passed to fmi2Instantiate (it imports the module named
in resources/slavemodule.txt), so rewriting the description does not affect how the FMU runs.
"""

from __future__ import annotations

import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Sequence

from .model_description import complete
from .variables import FmuVariable

__all__ = ["write_reproducible_zip", "rewrite_model_description", "MODEL_DESCRIPTION"]

#: Name of the model description inside an FMU.
MODEL_DESCRIPTION = "modelDescription.xml"

#: The earliest time a zip archive can store (MS-DOS epoch).
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)

#: Unix permissions written for regular files; shared libraries under binaries/ get the
#: executable bits, as compilers create them.
FILE_MODE = 0o644
BINARY_MODE = 0o755

#: zlib compression level (fixed so the output does not depend on zipfile's default). 6, not 9:
#: on hmmwv_front's 27 MB of tables and binaries level 9 took 2.7 s against 0.74 s for a file
#: 0.2 % smaller.
COMPRESS_LEVEL = 6

#: Entries never put into an FMU: byte-code caches differ from build to build.
SKIPPED_DIRECTORIES = {"__pycache__"}
SKIPPED_SUFFIXES = {".pyc", ".pyo"}


def _archive_files(src_dir: Path) -> list[tuple[str, Path]]:
    """(archive name, path) of every regular file below `src_dir`, sorted by archive name."""
    files = []
    for path in src_dir.rglob("*"):
        relative = path.relative_to(src_dir)
        if any(part in SKIPPED_DIRECTORIES for part in relative.parts):
            continue
        if path.suffix in SKIPPED_SUFFIXES or not path.is_file():
            continue
        files.append((relative.as_posix(), path))
    return sorted(files)


def write_reproducible_zip(src_dir: Path, fmu_path: Path) -> None:
    """Zip the content of `src_dir` into `fmu_path` so that equal content gives equal bytes.

    Entries are sorted by name, carry the timestamp 1980-01-01 00:00:00, Unix permissions
    0644 (0755 under binaries/), no extra fields and no comment, and are deflated at level 6.
    Directories get no entries of their own (FMI does not need them); ``__pycache__`` and
    ``*.pyc`` are left out. The archive is written to a temporary file beside `fmu_path` and
    then moved over it, so `fmu_path` never holds a half-written FMU. `fmu_path` must lie
    outside `src_dir`.
    """
    src_dir = Path(src_dir)
    fmu_path = Path(fmu_path)
    if not src_dir.is_dir():
        raise ValueError(f"write_reproducible_zip: {src_dir} is not a directory")
    if fmu_path.resolve().is_relative_to(src_dir.resolve()):
        raise ValueError(f"write_reproducible_zip: {fmu_path} must not lie inside {src_dir}")
    files = _archive_files(src_dir)
    if not any(name == MODEL_DESCRIPTION for name, _ in files):
        raise ValueError(f"write_reproducible_zip: {src_dir} has no {MODEL_DESCRIPTION}")

    fmu_path.parent.mkdir(parents=True, exist_ok=True)
    temporary = fmu_path.with_name(fmu_path.name + ".tmp")
    with zipfile.ZipFile(temporary, "w") as archive:
        for name, path in files:
            info = zipfile.ZipInfo(name, date_time=ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3  # Unix, so that external_attr means Unix permissions
            mode = BINARY_MODE if name.startswith("binaries/") else FILE_MODE
            info.external_attr = (0o100000 | mode) << 16  # regular file
            archive.writestr(info, path.read_bytes(), compress_type=zipfile.ZIP_DEFLATED,
                             compresslevel=COMPRESS_LEVEL)
    temporary.replace(fmu_path)


def rewrite_model_description(
    fmu_path_or_dir: Path,
    variables: Sequence[FmuVariable],
    *,
    out_path: Path | None = None,
    **complete_kwargs,
) -> bytes:
    """Complete the modelDescription.xml of an FMU (a .fmu file or an extracted folder).

    The keyword arguments are those of `model_description.complete` (model_name, description,
    guid, default_experiment, generation_tool, version, capabilities). For a folder the file
    is rewritten in place. For a .fmu file the archive is extracted to a temporary folder,
    the description replaced and the archive written again with `write_reproducible_zip`, to
    `out_path` or over the original. Returns the new model description.
    """
    source = Path(fmu_path_or_dir)
    if source.is_dir():
        if out_path is not None:
            raise ValueError("rewrite_model_description: out_path is only for .fmu files")
        description = source / MODEL_DESCRIPTION
        if not description.is_file():
            raise ValueError(f"rewrite_model_description: {source} has no {MODEL_DESCRIPTION}")
        xml = complete(description.read_bytes(), variables, **complete_kwargs)
        description.write_bytes(xml)
        return xml

    if not zipfile.is_zipfile(source):
        raise ValueError(f"rewrite_model_description: {source} is neither a folder nor an FMU (zip)")
    with tempfile.TemporaryDirectory(prefix="fmu_rewrite_") as temporary:
        folder = Path(temporary) / "fmu"
        with zipfile.ZipFile(source) as archive:
            _safe_extract(archive, folder)
        xml = rewrite_model_description(folder, variables, **complete_kwargs)
        write_reproducible_zip(folder, Path(out_path) if out_path is not None else source)
    return xml


def _safe_extract(archive: zipfile.ZipFile, folder: Path) -> None:
    """Extract an archive, refusing entries that would land outside `folder`."""
    folder.mkdir(parents=True)
    root = folder.resolve()
    for member in archive.infolist():
        target = (folder / member.filename).resolve()
        if not target.is_relative_to(root):
            raise ValueError(f"FMU entry {member.filename!r} points outside the archive")
        if member.is_dir():
            target.mkdir(parents=True, exist_ok=True)
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        with archive.open(member) as source, open(target, "wb") as destination:
            shutil.copyfileobj(source, destination)
