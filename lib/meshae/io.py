"""Reading and writing mesh sequences: one OBJ, PLY or OFF file per frame.

A sequence on disk is a folder (or a glob, or a list) of files that share one
connectivity: the same vertex count, the same faces, vertex ``i`` of every file
being the same point of the surface. :func:`load_sequence` turns such files into a
:class:`~meshae.MeshSequence` and :func:`save_sequence` writes one back, so that
``load_sequence(folder)`` after ``save_sequence(folder, seq)`` gives the same arrays
bit for bit.

Correspondence is everything here (the features of Section 3 of the paper compare
vertex ``i`` of frame ``m`` with vertex ``i`` of the rest shape), so nothing is
merged, reordered or dropped. OBJ and OFF files are read line by line here (a
general reader would drop unreferenced vertices, or copy them per material), PLY by
trimesh with ``process=False``, checked against the file's own counts. Anything
that does not read as a mesh is a :class:`~meshae.MeshError` naming the file, the
line and the problem, never a silently wrong mesh.

Long sequences: a later OBJ or OFF file whose face lines are the same text as the
first file's has the same faces, so only its vertex lines are parsed
(``benchmarks/io.py`` prints the time per vertex and frame).

Folder convention (written by :func:`save_sequence`, read by :func:`load_sequence`)::

    folder/frame_0000.obj ... frame_<N-1>.obj   the frames, in natural order
    folder/rest.obj                              the rest shape (not a frame)
    folder/parts.npz                             optional: part name -> (V,) bool mask

Taught in notebook 00 (``00_datasets.ipynb``).
"""

from __future__ import annotations

import glob as _glob
import io
import os
import re
import stat
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import trimesh

from .errors import MeshError
from .sequence import MeshSequence, collapsed_to_a_point

#: File extensions :func:`load_sequence` reads (compared case-insensitively).
MESH_EXTENSIONS = (".obj", ".ply", ".off")

#: Stem of the rest-shape file in a folder written by :func:`save_sequence`.
REST_STEM = "rest"

#: Name of the ground-truth parts file in such a folder.
PARTS_FILE = "parts.npz"

# 17 significant digits print every float64 so that parsing gives back the same bits.
_FLOAT = "%.17g"


# --------------------------------------------------------------------------- loading


def load_sequence(path_or_paths, rest=None) -> MeshSequence:
    """Load frames of one mesh from a folder, a glob or a list of OBJ/PLY/OFF files.

    Parameters
    ----------
    path_or_paths : str or Path, or a list of them
        * A folder: every ``.obj``/``.ply``/``.off`` file in it (case-insensitive;
          other files, sub-folders and hidden files such as macOS's ``._x.obj``
          are ignored), in natural order (``frame2.obj`` before
          ``frame10.obj``). A file named ``rest.<ext>`` is the rest shape and not a
          frame, and ``parts.npz`` (if present) gives the ``parts`` masks: the
          layout :func:`save_sequence` writes.
        * A glob pattern (contains ``*``, ``?`` or ``[``): the matching files, in
          natural order, taken literally (no ``rest``/``parts`` convention).
        * A list (or any iterable) of files: taken in the order given (not re-sorted).
        * One file: a sequence of one frame.
        Formats may be mixed as long as the connectivity matches.
    rest : None, int, or str/Path
        The rest shape p_1. ``None``: the folder's ``rest.<ext>`` if there is one,
        else the first frame. An ``int``: that index into the frame list (the rest
        is then also a frame). A path: that file; it is also a frame when it is one
        of the listed files, otherwise only the rest. In a folder with a
        ``rest.<ext>`` file, a different ``rest`` is refused (ambiguous).

    Returns
    -------
    MeshSequence
        ``frames`` (N, V, 3) float64 in file order, ``rest`` (V, 3), ``faces`` (F, 3)
        int64 exactly as in the files (polygons fanned into triangles), and
        ``name``: the folder's name, else the files' common stem.

    Raises
    ------
    MeshError
        Naming the file and the problem: unreadable or not a mesh, no vertices or no
        faces, faces with fewer than 3 vertices, face indices out of range,
        non-finite coordinates, a vertex count, face count or face list that differs
        from the first file's, an empty folder or glob, a bad ``parts.npz``.
    """
    frame_paths, rest_path, parts_path, name = _resolve_inputs(path_or_paths, rest)
    reference = rest_path if rest_path is not None else frame_paths[0]
    first = _read_mesh(reference)
    ref_verts, ref_faces = first[0], first[1]
    frames = np.empty((len(frame_paths),) + ref_verts.shape)
    for m, path in enumerate(frame_paths):
        if _same_file(path, reference):
            frames[m] = ref_verts
            continue
        verts, faces, _ = _read_mesh(path, first)
        _check_same_connectivity(path, verts, faces, reference, ref_verts, ref_faces)
        frames[m] = verts
    parts = _read_parts(parts_path, ref_verts.shape[0]) if parts_path is not None else {}
    return MeshSequence(name=name, faces=ref_faces, rest=ref_verts, frames=frames, parts=parts)


def frame_files(path_or_paths, rest=None) -> list[Path]:
    """The files :func:`load_sequence` reads as frames, in its order, for the same arguments (to name them)."""
    return _resolve_inputs(path_or_paths, rest)[0]


def rest_file(path_or_paths, rest=None) -> Path:
    """The file :func:`load_sequence` takes the rest shape from, for the same arguments (to name it in errors)."""
    frame_paths, rest_path, _, _ = _resolve_inputs(path_or_paths, rest)
    return rest_path if rest_path is not None else frame_paths[0]


def _resolve_inputs(path_or_paths, rest):
    """(frame paths, rest path or None meaning frame 0, parts path or None, name)."""
    rest_file = parts_path = None
    if not isinstance(path_or_paths, (str, os.PathLike)):
        frame_paths = [Path(p) for p in path_or_paths]
        if not frame_paths:
            raise MeshError("load_sequence: the list of files is empty")
        folders = [p for p in frame_paths if p.is_dir()]
        if folders:
            raise MeshError(f"{folders[0]} is a folder; give one folder, or a list of mesh files")
        name = _common_stem(frame_paths)
    elif os.path.isdir(path_or_paths):
        folder = Path(path_or_paths)
        named = [p for p in folder.iterdir() if p.suffix.lower() in MESH_EXTENSIONS and not p.name.startswith(".")]
        _refuse_broken_links(named)
        files = [p for p in named if p.is_file()]
        rest_files = [p for p in files if p.stem.lower() == REST_STEM]
        if len(rest_files) > 1:
            raise MeshError(f"{folder}: several rest files ({', '.join(sorted(p.name for p in rest_files))}); "
                            "keep one")
        frame_paths = sorted((p for p in files if p not in rest_files), key=_natural_key)
        if not frame_paths:
            what = f"only a rest file ({rest_files[0].name}) and no frames" if rest_files else "no mesh files"
            raise MeshError(f"{folder}: {what} (.obj, .ply, .off) in this folder")
        if rest_files:
            rest_file = rest_files[0]
            if rest is not None and not (isinstance(rest, (str, os.PathLike)) and _same_file(rest, rest_file)):
                raise MeshError(f"{folder}: the folder has its own rest shape {rest_file.name}, and the rest shape "
                                f"asked for ({rest}) differs; pass the frame files as a list or glob to choose "
                                "another")
        if (folder / PARTS_FILE).exists():
            parts_path = folder / PARTS_FILE
        name = folder.resolve().name
    elif _glob.has_magic(str(path_or_paths)):
        matches = [Path(p) for p in _glob.glob(str(path_or_paths))]
        _refuse_broken_links(matches)
        frame_paths = sorted((p for p in matches if p.is_file()), key=_natural_key)
        if not frame_paths:
            raise MeshError(f"{path_or_paths}: no files match this pattern")
        name = _common_stem(frame_paths)
    elif os.path.isfile(path_or_paths):
        frame_paths = [Path(path_or_paths)]
        name = _common_stem(frame_paths)
    else:
        raise MeshError(f"{path_or_paths}: no such file or folder")

    if rest_file is not None:
        return frame_paths, rest_file, parts_path, name
    if rest is None:
        return frame_paths, None, parts_path, name
    if isinstance(rest, (int, np.integer)) and not isinstance(rest, bool):
        if not -len(frame_paths) <= rest < len(frame_paths):
            raise MeshError(f"load_sequence: rest={rest} is not an index into the {len(frame_paths)} frame files")
        return frame_paths, frame_paths[rest], parts_path, name
    if isinstance(rest, (str, os.PathLike)):
        rest = Path(rest)
        if not rest.is_file():
            raise MeshError(f"{rest}: rest file does not exist")
        return frame_paths, rest, parts_path, name
    raise MeshError(f"load_sequence: rest must be None, an int index or a path, got {type(rest).__name__}")


def _refuse_broken_links(paths):
    """A frame whose file is a link to nothing would otherwise drop out of the sequence without a word."""
    for path in paths:
        if path.is_symlink() and not path.exists():
            raise MeshError(f"{path}: a link to {os.readlink(path)}, which does not exist (restore its target "
                            "or remove the link)")


def natural_order(paths) -> list[Path]:
    """``paths`` sorted as a person numbers frames: runs of digits by value, so ``frame2`` before ``frame10``."""
    return sorted((Path(p) for p in paths), key=_natural_key)


def _natural_key(path: Path):
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", str(path))]


def _common_stem(paths) -> str:
    stems = [p.stem for p in paths]
    name = os.path.commonprefix(stems).rstrip("0123456789_-. ")
    return name or paths[0].resolve().parent.name or "sequence"


def _same_file(a, b) -> bool:
    return os.path.realpath(a) == os.path.realpath(b)


def _check_same_connectivity(path, verts, faces, ref_path, ref_verts, ref_faces):
    if verts.shape[0] != ref_verts.shape[0]:
        raise MeshError(f"{path}: {verts.shape[0]} vertices, but {ref_path} has {ref_verts.shape[0]}")
    if faces.shape[0] != ref_faces.shape[0]:
        raise MeshError(f"{path}: {faces.shape[0]} triangles, but {ref_path} has {ref_faces.shape[0]}")
    differ = np.flatnonzero((faces != ref_faces).any(axis=1))
    if differ.size:
        k = int(differ[0])
        raise MeshError(f"{path}: triangle {k} is {faces[k].tolist()}, but in {ref_path} it is "
                        f"{ref_faces[k].tolist()} ({differ.size} triangles differ); the files must share "
                        "one connectivity")


def _read_mesh(path: Path, reference=None):
    """Read one file: ((V, 3) float64 vertices exactly as in the file and in its order, (F, 3) int64 triangles, key).

    OBJ and OFF are read line by line here (:func:`_read_obj`, :func:`_read_off`), PLY by trimesh. ``key`` is
    the text that fixes the faces (an OBJ's face lines, an OFF's header and face lines; None for PLY and for an
    OBJ with relative indices): when ``reference`` (an earlier result) has the same key, its faces are reused,
    because the same text gives the same faces.
    """
    ext = path.suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise MeshError(f"{path}: not a mesh file (expected one of {', '.join(MESH_EXTENSIONS)})")
    try:
        data = path.read_bytes()
    except OSError as err:
        raise MeshError(f"{path}: cannot read the file ({err.strerror or err})") from err
    if ext == ".ply":
        verts, faces, key = _read_ply(path, data)
    else:
        # utf-8-sig: editors on Windows start files with a byte-order mark, which would hide the first line;
        # CR alone ends lines in files from classic Mac OS tools
        text = data.decode("utf-8-sig", errors="replace").replace("\r\n", "\n").replace("\r", "\n")
        known = None if reference is None else reference[2]
        verts, faces, key = (_read_obj if ext == ".obj" else _read_off)(path, text, known)
        if faces is None:
            faces = reference[1]
    if verts.shape[0] == 0:
        raise MeshError(f"{path}: no vertices (an empty file, or no {ext[1:].upper()} mesh data)")
    if faces.shape[0] == 0:
        raise MeshError(f"{path}: {len(verts)} vertices but no faces (a point cloud, not a mesh)")
    if faces.min() < 0 or faces.max() >= verts.shape[0]:
        raise MeshError(f"{path}: face indices must lie in [0, {verts.shape[0]}), got "
                        f"[{faces.min()}, {faces.max()}]")
    return _check_finite(path, verts), faces, key


def _read_obj(path: Path, text: str, known=None):
    """(vertices, triangles, key) of an OBJ's text; triangles None when its face lines are ``known``'s text.

    Only ``v`` and ``f`` lines count (``vt``, ``vn``, groups and materials are skipped, so no vertex is dropped or
    copied); ``#`` starts a comment, a backslash at a line's end continues it, and only spaces and tabs separate
    words. A ``v`` line's first three numbers are x y z; an ``f`` line's words start with 1-based vertex
    indices (``i/t/n`` keeps i), negative ones counting back from the last ``v`` line before it, and polygons
    are fanned into triangles.
    """
    text = text.replace("\\\n", "")
    if "#" in text:
        _refuse_windows_nonfinite(path, text)
    v_lines, f_lines, v_before = [], [], []
    for line in text.split("\n"):
        head = line.lstrip(" \t")[:2]
        if head in ("v ", "v\t"):
            v_lines.append(line)
        elif head in ("f ", "f\t"):
            f_lines.append(line)
            v_before.append(len(v_lines))
    verts = _vertex_lines(path, v_lines, last_line=not f_lines)
    key = "\n".join(f_lines)
    if known is not None and key == known:
        return verts, None, key
    indices, sizes = _face_indices(path, f_lines)
    relative = indices < 0
    if relative.any():   # -1 is the last v line before the face: the same text means other faces elsewhere
        indices[relative] += np.repeat(np.array(v_before, np.int64), sizes)[relative] + 1
        key = None
    bad = np.flatnonzero((indices < 1) | (indices > len(v_lines)))
    if bad.size:
        face = int(np.searchsorted(np.cumsum(sizes), bad[0], side="right"))
        raise MeshError(f"{path}: face {face} refers to vertex {int(indices[bad[0]])}, but the file has "
                        f"{len(v_lines)} vertices (OBJ indices run from 1)")
    return verts, _fan(indices - 1, sizes), key


def _words(lines) -> list:
    """Each line's words after its first (the keyword): split at spaces and tabs only, comments removed."""
    return [[w for w in line.split("#", 1)[0].replace("\t", " ").split(" ") if w][1:] for line in lines]


def _plain_table(lines, keyword):
    """(L, 3) object array of the words after ``keyword`` (None: an OFF line, no keyword) when every line is
    exactly that and three words of plain ASCII (the common case, split at once); None otherwise."""
    joined = "\n".join(lines)
    if "#" in joined or "/" in joined or not joined.isascii() or any(c in joined for c in _OTHER_SPACE):
        return None
    width = 3 if keyword is None else 4
    table = np.array(joined.split(), dtype=object)
    if len(table) != width * len(lines):
        return None
    table = table.reshape(-1, width)
    return table if keyword is None else table[:, 1:] if (table[:, 0] == keyword).all() else None


_OTHER_SPACE = "\x0b\x0c\x1c\x1d\x1e\x1f"   # what str.split splits at in ASCII text besides " \t\n\r"


def _face_indices(path: Path, f_lines):
    """The flat vertex indices (as written) of an OBJ's faces and the number on each face."""
    plain = _plain_table(f_lines, "f")
    if plain is not None:
        try:
            return plain.astype(np.int64).ravel(), np.full(len(f_lines), 3, np.int64)
        except (ValueError, OverflowError):
            pass                                  # named below
    rows = [[w.split("/", 1)[0] for w in words] for words in _words(f_lines)]
    for k, row in enumerate(rows):
        if len(row) < 3:
            n = len(row)
            raise MeshError(f"{path}: face {k} has {n} {'vertex' if n == 1 else 'vertices'}; a face needs at least 3"
                            + (_CUT_SHORT if k == len(rows) - 1 else ""))
    try:
        indices = np.array([i for row in rows for i in row], dtype=object).astype(np.int64)
    except ValueError as err:
        raise MeshError(f"{path}: a face has a vertex index that is not an integer ({err})") from err
    except OverflowError:
        raise MeshError(f"{path}: a face has a vertex index too large to be one of the file's vertices") from None
    return indices, np.array([len(row) for row in rows], np.int64)


def _fan(indices: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Triangles (T, 3) of polygons given as flat vertex ``indices`` and the number of each: (0, k, k + 1)."""
    if (sizes == 3).all():
        return indices.reshape(-1, 3)
    start = np.cumsum(sizes) - sizes
    face = np.repeat(np.arange(len(sizes)), sizes - 2)
    k = np.arange(len(face)) - np.repeat(np.cumsum(sizes - 2) - (sizes - 2), sizes - 2) + 1
    return np.stack([indices[start[face]], indices[start[face] + k], indices[start[face] + k + 1]], axis=1)


def _read_off(path: Path, text: str, known=None):
    """(vertices, triangles, key) of an OFF or COFF file's text; triangles None when its header and face lines
    are ``known``'s text. ``#`` starts a comment; the counts follow ``OFF`` on its line or the next; a vertex
    line's first three numbers are x y z (colours may follow); a face line is n and n 0-based indices."""
    lines = [ln.strip() for ln in (line.split("#", 1)[0] for line in text.split("\n")) if ln.strip()]
    head = lines[0].split() if lines else []
    start = 1 if len(head) > 1 else 2                # "OFF V F E" on one line, or "OFF" and then "V F E"
    counts = (head[1:] if len(head) > 1 else lines[1].split() if len(lines) > 1 else [])[:2]
    if not head or head[0] not in ("OFF", "COFF") or len(counts) < 2 or not all(c.isdigit() for c in counts):
        raise MeshError(f"{path}: not an OFF file (no 'OFF' header with vertex and face counts)")
    n_verts, n_faces = int(counts[0]), int(counts[1])
    v_lines = lines[start:start + n_verts]
    f_lines = lines[start + n_verts:start + n_verts + n_faces]
    if len(v_lines) < n_verts or len(f_lines) < n_faces:
        raise MeshError(f"{path}: the header's vertex and face counts ({n_verts}, {n_faces}) do not match the "
                        "lines that follow them")
    verts = _vertex_lines(path, v_lines, keyword=None)
    key = "\n".join(lines[:start] + f_lines)
    if known is not None and key == known:
        return verts, None, key
    try:
        rows = [[int(w) for w in line.split()] for line in f_lines]
    except ValueError as err:
        raise MeshError(f"{path}: a face has a vertex index that is not an integer ({err})") from err
    for k, row in enumerate(rows):
        if row[0] < 3 or len(row) < row[0] + 1:
            raise MeshError(f"{path}: face {k} ('{f_lines[k]}') does not list 3 or more vertices")
    sizes = np.array([row[0] for row in rows], np.int64)
    return verts, _fan(np.array([i for row in rows for i in row[1:row[0] + 1]], np.int64), sizes), key


def _read_ply(path: Path, data: bytes):
    """(vertices, triangles, None) of a PLY file by trimesh, checked against the file's own counts."""
    try:
        mesh = trimesh.load(io.BytesIO(data), file_type="ply", process=False, maintain_order=True)
    except Exception as err:  # trimesh raises anything from IndexError to struct.error on bad files
        raise MeshError(f"{path}: cannot read as PLY ({type(err).__name__}: {err})") from err
    verts = np.asarray(getattr(mesh, "vertices", np.empty((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(mesh, "faces", np.empty((0, 3))), dtype=np.int64).reshape(-1, 3)
    raw = mesh.metadata.get("_ply_raw", {}) if hasattr(mesh, "metadata") else {}
    if "vertex" in raw and verts.shape[0] != int(raw["vertex"]["length"]):
        raise MeshError(f"{path}: the file has {raw['vertex']['length']} vertices but trimesh read "
                        f"{verts.shape[0]}; refusing a mesh whose vertex order may not be the file's")
    if "face" in raw and faces.shape[0] < int(raw["face"]["length"]):
        raise MeshError(f"{path}: the file's faces make {raw['face']['length']} triangles but trimesh read "
                        f"{faces.shape[0]} (a face with fewer than 3 vertices?)")
    return verts, faces, None


def _check_finite(path: Path, verts: np.ndarray) -> np.ndarray:
    bad = np.flatnonzero(~np.isfinite(verts).all(axis=1))
    if bad.size:
        raise MeshError(f"{path}: non-finite coordinates at vertices {bad[:5].tolist()}"
                        + (f" and {bad.size - 5} more" if bad.size > 5 else ""))
    if collapsed_to_a_point(verts):
        raise MeshError(f"{path}: every vertex is at the same point {verts[0].tolist()} (an exporter that wrote "
                        "an empty frame?); such a frame has no deformation gradient to analyse")
    return verts


def _refuse_windows_nonfinite(path: Path, text: str) -> None:
    """A NaN or infinity that a Windows C library printed (``1.#QNAN``, ``-1.#IND``, ``1.#INF``) starts with a
    number and goes on with "#", which would otherwise be cut off as a comment, leaving a shorter line."""
    for match in _WINDOWS_NONFINITE.finditer(text):   # starts with a literal "#": fast on a long text
        start = text.rfind("\n", 0, match.start()) + 1
        before = text[start:match.start()]
        if "#" in before or not re.match(r"[ \t]*v[ \t].*\d\.?$", before):
            continue   # in a comment ("# v1.#INFO"), or not on a vertex line
        end = text.find("\n", match.end())
        line = text[start:end if end >= 0 else len(text)].strip()
        word = re.split(r"[ \t]", text[start:match.end()])[-1]
        raise MeshError(f"{path}: line {text.count(chr(10), 0, start) + 1} ('{line}') has a coordinate written as "
                        f"'{word}', how Windows C libraries print a NaN or an infinity: the exporter wrote "
                        "non-finite coordinates")


_WINDOWS_NONFINITE = re.compile(r"#(?:QNAN|SNAN|IND|INF)\w*", flags=re.IGNORECASE)
_CUT_SHORT = " (it is the file's last line: was the file cut short?)"


def _vertex_lines(path: Path, lines, last_line: bool = False, keyword: str = "v") -> np.ndarray:
    """(V, 3) float64: the first three words after ``keyword`` on each line (x y z; more, a weight or a colour,
    are ignored), each by float() of its text, so every coordinate is the double nearest it; the error names the
    first bad line. ``last_line``: the last line ends the file's data (no face follows), so a short one was cut
    short."""
    if not lines:
        return np.empty((0, 3))
    plain = _plain_table(lines, keyword)
    if plain is not None:
        try:
            return plain.astype(np.float64)
        except ValueError:
            pass                                  # named below
    rows = _words(lines) if keyword else [line.split() for line in lines]
    for i, row in enumerate(rows):
        if len(row) < 3:
            n = len(row)
            raise MeshError(f"{path}: vertex {i} ('{lines[i].strip()}') has {n} coordinate{'' if n == 1 else 's'}; "
                            "a vertex needs 3" + (_CUT_SHORT if last_line and i == len(rows) - 1 else ""))
    try:
        return np.array([row[:3] for row in rows], dtype=object).astype(np.float64)
    except ValueError:
        for i, row in enumerate(rows):   # only on the error path: find the first line that does not parse
            try:
                np.array(row[:3], dtype=object).astype(np.float64)
            except ValueError:
                hint = (" (a NaN or an infinity, as a C library printed it: the exporter wrote non-finite "
                        "coordinates)" if re.search(r"nan|inf", " ".join(row), flags=re.IGNORECASE) else "")
                raise MeshError(f"{path}: vertex {i} ('{lines[i].strip()}') is not three numbers{hint}") from None
        raise


def _read_parts(path: Path, n_verts: int) -> dict:
    try:
        with np.load(path, allow_pickle=False) as archive:
            parts = {key: archive[key] for key in archive.files}
    except Exception as err:  # a truncated or foreign file: zipfile, pickle or value errors
        raise MeshError(f"{path}: cannot read the parts file ({type(err).__name__}: {err})") from err
    for key, mask in parts.items():
        if mask.shape != (n_verts,) or mask.dtype != bool:
            raise MeshError(f"{path}: part {key!r} must be a ({n_verts},) bool mask, got {mask.dtype} {mask.shape}")
    return parts


# --------------------------------------------------------------------------- saving


def save_sequence(folder, seq: MeshSequence, fmt: str = "obj", overwrite: bool = False) -> list[Path]:
    """Write ``seq`` to ``folder``: one file per frame, the rest shape, the parts.

    Layout (what :func:`load_sequence` reads back from the folder)::

        folder/frame_0000.<fmt> ... frame_<N-1>.<fmt>   zero-padded to fit N (at least 4 digits)
        folder/rest.<fmt>                               the rest shape; not a frame on loading
        folder/parts.npz                                part name -> (V,) bool mask, only if seq.parts

    ``load_sequence(folder)`` then gives back the same ``rest``, ``frames``, ``faces``
    and ``parts``, bit for bit: OBJ and OFF coordinates are written with 17
    significant digits (enough for any float64), PLY as binary little-endian
    float64 (trimesh's own writers round to fixed decimals or to float32).

    Parameters
    ----------
    folder : str or Path
        Created if missing.
    seq : MeshSequence
    fmt : {"obj", "ply", "off"}
    overwrite : bool
        Existing files of the layout above are replaced only if True; otherwise a
        MeshError names the first one. Other mesh files in the folder are always
        refused (they would be read back as frames); remove them first.

    Returns
    -------
    list of Path
        The files written, frames first.

    Every file is first written to a temporary file in the folder and renamed into
    place only when all are written, so an interrupted or failed save leaves no
    truncated file and, unless it fails during the final renames, no new file at all.
    """
    fmt = str(fmt).lower().lstrip(".")
    if fmt not in ("obj", "ply", "off"):
        raise MeshError(f"save_sequence: fmt must be 'obj', 'ply' or 'off', got {fmt!r}")
    folder = Path(folder)
    if seq.n_frames == 0:
        raise MeshError(f"save_sequence: sequence {seq.name!r} has no frames to write")
    if folder.exists() and not folder.is_dir():
        raise MeshError(f"{folder}: exists and is not a folder")
    folder.mkdir(parents=True, exist_ok=True)

    width = max(4, len(str(seq.n_frames - 1)))
    names = [f"frame_{m:0{width}d}.{fmt}" for m in range(seq.n_frames)] + [f"{REST_STEM}.{fmt}"]
    shapes = list(seq.frames) + [seq.rest]
    parts_target = folder / PARTS_FILE
    targets = [folder / n for n in names] + ([parts_target] if seq.parts else [])
    _check_targets(folder, targets, overwrite)
    stale_parts = not seq.parts and parts_target.exists()
    if stale_parts and not overwrite:
        raise MeshError(f"{parts_target}: exists and this sequence has no parts (pass overwrite=True to remove it)")

    encode = {"obj": _obj_bytes, "off": _off_bytes, "ply": _ply_bytes}[fmt]
    faces_block = _faces_block(fmt, seq.faces)
    temps = []
    try:
        for target, verts in zip(targets, shapes):
            temps.append(_write_temp(target, encode(verts, seq.faces, faces_block)))
        if seq.parts:
            temps.append(_write_temp(parts_target, _npz_bytes(seq.parts)))
    except BaseException:
        for temp in temps:
            _remove_quietly(temp)
        raise
    for temp, target in zip(temps, targets):
        os.replace(temp, target)
    if stale_parts:
        parts_target.unlink()
    return targets


def save_mesh(path, verts, faces, overwrite: bool = False) -> Path:
    """Write one mesh (V, 3) float64 with faces (F, 3) to ``path``; the format is the extension's.

    The same writers as :func:`save_sequence` (coordinates that read back bit for bit), through a temporary
    file in the same folder renamed into place, so ``path`` is never left truncated. An existing ``path`` is
    replaced only if ``overwrite``; a MeshError names the file otherwise, or an extension other than
    .obj, .ply, .off.
    """
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("obj", "ply", "off"):
        raise MeshError(f"{path}: the mesh format is chosen by the extension: .obj, .ply or .off")
    if path.exists() and not overwrite:
        raise MeshError(f"{path}: exists (pass overwrite=True to replace it)")
    verts = np.asarray(verts, np.float64)
    faces = np.asarray(faces, np.int64)
    if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"{path}: a mesh needs vertices (V, 3) and triangles (F, 3), got {verts.shape} and "
                        f"{faces.shape}")
    encode = {"obj": _obj_bytes, "off": _off_bytes, "ply": _ply_bytes}[fmt]
    return write_atomic(path, encode(verts, faces, _faces_block(fmt, faces)))


def write_atomic(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder, renamed into place.

    The one way meshae writes a file (meshes, models, checkpoints, the command line's reports and renders):
    an interruption at any point leaves either the old ``path`` or the new one, never a truncated file, and
    no temporary file behind. Creates missing parent folders; replaces an existing ``path`` (callers check
    ``overwrite`` first). Returns ``path`` as a Path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temp = _write_temp(path, data)
    try:
        os.replace(temp, path)
    except BaseException:
        _remove_quietly(temp)
        raise
    return path


def _npz_bytes(arrays: dict) -> bytes:
    """An ``.npz`` archive of ``arrays`` (by hand: ``np.savez(f, **parts)`` fails on a part named "file")."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for key, array in arrays.items():
            with archive.open(f"{key}.npy", "w") as member:
                np.lib.format.write_array(member, np.asarray(array), allow_pickle=False)
    return buffer.getvalue()


def _check_targets(folder: Path, targets, overwrite: bool):
    for target in targets:
        if target.exists() and not overwrite:
            raise MeshError(f"{target}: exists (pass overwrite=True to replace it)")
    planned = {t.name for t in targets}
    for other in sorted(folder.iterdir(), key=_natural_key):
        if other.suffix.lower() in MESH_EXTENSIONS and other.name not in planned:
            raise MeshError(f"{other}: a mesh file that is not part of this sequence; load_sequence would read it "
                            "as a frame, so remove it or save into another folder")


def _write_temp(target: Path, data: bytes) -> Path:
    fd, temp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        os.fchmod(fd, _file_mode(target))   # mkstemp's 0600 would follow the file into place
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
    except BaseException:
        _remove_quietly(Path(temp))
        raise
    return Path(temp)


def _file_mode(target: Path) -> int:
    """The permissions ``target`` gets: those of the file it replaces, else what open() would give (0666 less the
    umask), so that results on a shared machine are as readable as any file the user writes."""
    try:
        return stat.S_IMODE(target.stat().st_mode)
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def _remove_quietly(path: Path):
    try:
        os.unlink(path)
    except OSError:
        pass


def _faces_block(fmt: str, faces: np.ndarray) -> bytes:
    """The face part of a file, the same for every frame, so it is formatted once."""
    if fmt == "obj":
        return (("f %d %d %d\n" * len(faces)) % tuple((faces + 1).ravel().tolist())).encode()
    if fmt == "off":
        return (("3 %d %d %d\n" * len(faces)) % tuple(faces.ravel().tolist())).encode()
    if faces.size and faces.max() > np.iinfo(np.int32).max:
        raise MeshError("save_sequence: PLY faces are written as int32, and the mesh has more vertices than that")
    packed = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    packed["n"] = 3
    packed["i"] = faces
    return packed.tobytes()


def _coords_text(prefix: str, verts: np.ndarray) -> str:
    line = f"{prefix}{_FLOAT} {_FLOAT} {_FLOAT}\n"
    return (line * len(verts)) % tuple(verts.ravel().tolist())


def _obj_bytes(verts, faces, faces_block) -> bytes:
    return b"# meshae.io.save_sequence\n" + _coords_text("v ", verts).encode() + faces_block


def _off_bytes(verts, faces, faces_block) -> bytes:
    return f"OFF\n{len(verts)} {len(faces)} 0\n".encode() + _coords_text("", verts).encode() + faces_block


def _ply_bytes(verts, faces, faces_block) -> bytes:
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment meshae.io.save_sequence\n"
        f"element vertex {len(verts)}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    return header.encode() + np.ascontiguousarray(verts, dtype="<f8").tobytes() + faces_block
