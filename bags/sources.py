"""Read posed RGB-D sequences from the ScanNet-family folder layouts, one frame at a time.

Supported layouts (``open_sequence`` picks one from the path and says what it expected when
none matches):

``posed_images``
    mmdetection3d / EmbodiedScan / ISO export: ``<scene>/NNNNN.jpg`` colour, ``NNNNN.png`` depth
    (16-bit, millimetres; optional: the mmdetection3d export has none), ``NNNNN.txt`` 4x4
    camera-to-world pose, and ``intrinsic.txt`` (the colour intrinsics, 4x4) or
    ``intrinsic_color.txt`` (+ optional ``intrinsic_depth.txt``).
``sensreader``
    ScanNet's SensReader export: ``color/<i>.jpg``, ``depth/<i>.png``, ``pose/<i>.txt``,
    ``intrinsic/intrinsic_color.txt``, ``intrinsic/intrinsic_depth.txt`` (names are not zero
    padded: frames are sorted numerically), optional ``intrinsic/extrinsic_color.txt`` and
    ``extrinsic_depth.txt`` (4x4 each, see :func:`T_color_depth_from_extrinsics`).
``sens``
    A ScanNet ``<scene>.sens`` file, read directly and streamed (:mod:`bags.sens`).
``occscannet``
    One Occ-ScanNet scene, ``<root>/gathered_data/<scene>/NNNNN.pkl`` (dict with ``cam_pose``
    4x4 camera-to-world, ``intrinsic`` of the colour image, ``img`` / ``depth_gt`` paths, and the
    ``target_1_4`` labels). Images are taken from ``<root>/posed_images/<scene>/NNNNN.{jpg,png}``
    (what EmbodiedOcc itself reads); the ``img`` / ``depth_gt`` fields are the fallback.
``embodiedocc``
    One EmbodiedOcc-ScanNet scene, ``<root>/global_occ_package/<scene>.pkl``: the frames are the
    Occ-ScanNet per-frame pkls of its ``valid_img_paths``, sorted by frame number. Those paths were
    written on the authors' machine; they are re-rooted on the first of: the path as written,
    ``<root>`` itself, ``occscannet_root`` (argument), or a sibling ``<root>/../occscannet``.

Frames are ``SourceFrame`` objects (colour uint8, depth uint16 mm at its own size, one K per
image, ``T_world_cam`` in the OpenCV optical frame: z forward, x right, y down). Frames whose pose
is not finite (ScanNet marks lost tracking with ``-inf``) are skipped and listed in
``Sequence.skipped_frame_ids``. Per-frame pkls are read with ``pickle``: only open datasets you
trust.
"""

from __future__ import annotations

import pickle
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bags.errors import SourceError
from tgsformer_core.geometry.conventions import scale_intrinsics

LAYOUTS = ("posed_images", "sensreader", "occscannet", "embodiedocc", "sens")
_DIGITS = re.compile(r"^\d+$")
_ROTATION_TOL = 1e-3  # |R^T R - I| allowed in a source pose (ScanNet writes 6 decimals)


@dataclass(frozen=True)
class SourceFrame:
    """One posed RGB(-D) observation read from a source sequence.

    Attributes:
        index: position of the frame in the source order (0-based, skipped frames counted).
        frame_id: the source's name of the frame (file stem, e.g. ``"00042"``).
        rgb: ``[H, W, 3] uint8`` RGB.
        K_color: ``[3, 3] float64`` pinhole intrinsics of ``rgb`` (pixels).
        T_world_cam: ``[4, 4] float64`` colour optical frame -> world (metres), finite.
        depth_mm: ``[Hd, Wd] uint16`` depth in millimetres (0 = invalid), or None.
        K_depth: ``[3, 3] float64`` intrinsics of ``depth_mm``, or None without depth.
        rgb_path: file the colour image came from.
        depth_path: file the depth image came from, or None.
        gt_path: per-frame ground-truth file (Occ-ScanNet / EmbodiedOcc pkl), or None.
        T_color_depth: ``[4, 4] float64`` depth optical -> colour optical frame when the source
            gives the sensors' extrinsics (ScanNet), else None (depth in the colour frame).
    """

    index: int
    frame_id: str
    rgb: np.ndarray
    K_color: np.ndarray
    T_world_cam: np.ndarray
    depth_mm: np.ndarray | None = None
    K_depth: np.ndarray | None = None
    rgb_path: Path | None = None
    depth_path: Path | None = None
    gt_path: Path | None = None
    T_color_depth: np.ndarray | None = None


@dataclass(frozen=True)
class _FrameRef:
    """Where one frame's files are; nothing is read until ``Sequence`` loads it."""

    frame_id: str
    rgb_path: Path | None  # None: take the pkl's ``img`` field
    depth_path: Path | None
    pose_txt: Path | None = None  # pose from a 4x4 text file ...
    pkl: Path | None = None  # ... or from an Occ-ScanNet per-frame pkl (pose + intrinsics)
    gt_path: Path | None = None


@dataclass
class Sequence:
    """An ordered posed RGB(-D) sequence; iterate it to read the frames.

    Attributes:
        src: the path the sequence was opened from.
        layout: one of ``LAYOUTS``.
        scene: scene id (folder or pkl stem).
        has_depth: whether every frame has a depth image.
        gt: JSON-able description of where the ground truth is (None when the layout has none).
        notes: things the reader assumed (e.g. depth intrinsics scaled from colour).
        skipped_frame_ids: frames skipped for a non-finite pose by the last iteration.
    """

    src: Path
    layout: str
    scene: str
    _refs: list[_FrameRef]
    _K_color: np.ndarray | None = None  # [3, 3] when the layout has one intrinsics file
    _K_depth: np.ndarray | None = None
    has_depth: bool = False
    gt: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)
    skipped_frame_ids: list[str] = field(default_factory=list)
    _scaled_note_done: bool = False
    T_color_depth: np.ndarray | None = None
    """``[4, 4]`` depth optical -> colour optical from the source's extrinsics, or None."""

    def __len__(self) -> int:
        """Number of candidate frames (including those a non-finite pose will skip)."""
        return len(self._refs)

    @property
    def frame_ids(self) -> list[str]:
        return [r.frame_id for r in self._refs]

    def __iter__(self) -> Iterator[SourceFrame]:
        return self.frames()

    def frames(self, stride: int = 1, max_frames: int | None = None) -> Iterator[SourceFrame]:
        """Yield every ``stride``-th frame with a finite pose, at most ``max_frames`` of them.

        ``skipped_frame_ids`` is reset at the start and lists the frames skipped for a
        non-finite pose.
        """
        if not isinstance(stride, int) or stride < 1:
            raise ValueError(f"stride: expected an int >= 1, got {stride!r}")
        if max_frames is not None and (not isinstance(max_frames, int) or max_frames < 1):
            raise ValueError(f"max_frames: expected None or an int >= 1, got {max_frames!r}")
        self.skipped_frame_ids = []
        n = 0
        for index in range(0, len(self._refs), stride):
            if max_frames is not None and n >= max_frames:
                return
            frame = self.load(index)
            if frame is None:
                self.skipped_frame_ids.append(self._refs[index].frame_id)
                continue
            n += 1
            yield frame

    def load(self, index: int) -> SourceFrame | None:
        """Read frame ``index`` (source order); None when its pose is not finite."""
        ref = self._refs[index]
        pkl: dict[str, Any] | None = None
        if ref.pkl is not None:
            pkl = _load_pkl(ref.pkl)
            T = _matrix(_pkl_field(pkl, "cam_pose", ref.pkl), (4, 4), f"{ref.pkl}: cam_pose")
            K_color = _matrix(_pkl_field(pkl, "intrinsic", ref.pkl), None, f"{ref.pkl}: intrinsic")
            K_color = _intrinsics_3x3(K_color, f"{ref.pkl}: intrinsic")
        else:
            assert ref.pose_txt is not None and self._K_color is not None
            T = _read_matrix_txt(ref.pose_txt, (4, 4), "camera-to-world pose")
            K_color = self._K_color
        if not np.isfinite(T).all():
            return None
        where = str(ref.pose_txt or ref.pkl)
        _check_rigid(T, where)

        rgb_path = ref.rgb_path
        if rgb_path is None:
            assert pkl is not None and ref.pkl is not None
            rgb_path = _resolve_recorded(_pkl_field(pkl, "img", ref.pkl), _roots_of(ref.pkl), f"{ref.pkl}: img")
        rgb = read_rgb(rgb_path)

        depth = K_depth = None
        depth_path = ref.depth_path
        if self.has_depth:
            if depth_path is None:
                assert pkl is not None and ref.pkl is not None
                depth_path = _resolve_recorded(
                    _pkl_field(pkl, "depth_gt", ref.pkl), _roots_of(ref.pkl), f"{ref.pkl}: depth_gt"
                )
            depth = read_depth_mm(depth_path)
            if self._K_depth is not None:
                K_depth = self._K_depth
            else:
                K_depth = scale_intrinsics(K_color, rgb.shape[:2], depth.shape)
                if depth.shape != rgb.shape[:2] and not self._scaled_note_done:
                    self.notes.append(
                        f"no depth intrinsics in the source: K_depth = K_color scaled from "
                        f"{rgb.shape[1]}x{rgb.shape[0]} to {depth.shape[1]}x{depth.shape[0]}"
                    )
                    self._scaled_note_done = True
        return SourceFrame(
            index=index, frame_id=ref.frame_id, rgb=rgb, K_color=K_color, T_world_cam=T,
            depth_mm=depth, K_depth=K_depth, rgb_path=rgb_path, depth_path=depth_path, gt_path=ref.gt_path,
            T_color_depth=self.T_color_depth if depth is not None else None,
        )  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Layout detection
# ----------------------------------------------------------------------------------------------
_EXPECTED = (
    "expected one of: a posed_images scene folder (NNNNN.jpg + NNNNN.txt poses + intrinsic.txt or "
    "intrinsic_color.txt), a ScanNet SensReader export (color/, depth/, pose/, intrinsic/), an "
    "Occ-ScanNet scene <root>/gathered_data/<scene>/ of per-frame .pkl files, or an "
    "EmbodiedOcc-ScanNet scene file <root>/global_occ_package/<scene>.pkl"
)


def detect_layout(src: Path | str) -> str:
    """Name of the layout at ``src`` (one of ``LAYOUTS``); ``SourceError`` when none matches."""
    src = Path(src)
    if not src.exists():
        raise SourceError(f"{src}: source does not exist; {_EXPECTED}")
    if src.is_file():
        if src.suffix == ".pkl" and src.parent.name == "global_occ_package":
            return "embodiedocc"
        if src.suffix == ".sens":
            return "sens"
        raise SourceError(f"{src}: is a file; {_EXPECTED}")
    if (src / "color").is_dir() and (src / "pose").is_dir():
        return "sensreader"
    if src.parent.name == "gathered_data" and any(src.glob("*.pkl")):
        return "occscannet"
    if any(_DIGITS.match(p.stem) for p in src.glob("*.jpg")):
        return "posed_images"
    hint = ""
    if (src / "gathered_data").is_dir():
        hint = f" ({src} looks like an Occ-ScanNet root: pass one scene, {src / 'gathered_data'}/<scene>)"
    elif (src / "global_occ_package").is_dir():
        hint = f" ({src} looks like an EmbodiedOcc-ScanNet root: pass {src / 'global_occ_package'}/<scene>.pkl)"
    elif (src / "posed_images").is_dir():
        hint = f" ({src} has a posed_images/ folder: pass one scene, {src / 'posed_images'}/<scene>)"
    raise SourceError(f"{src}: no known sequence layout found{hint}; {_EXPECTED}")


def open_sequence(src: Path | str, *, occscannet_root: Path | str | None = None) -> Sequence:
    """Open the sequence at ``src``, detecting its layout (see the module docstring).

    Args:
        src: a scene folder, or an EmbodiedOcc ``global_occ_package/<scene>.pkl``.
        occscannet_root: where the Occ-ScanNet ``gathered_data`` / ``posed_images`` of an
            EmbodiedOcc scene live when they are not beside it.
    """
    src = Path(src)
    layout = detect_layout(src)
    if layout == "posed_images":
        return _open_posed_images(src)
    if layout == "sensreader":
        return _open_sensreader(src)
    if layout == "occscannet":
        return _open_occscannet(src)
    if layout == "sens":
        from bags.sens import open_sens_sequence

        return open_sens_sequence(src)  # type: ignore[return-value]  # the same interface, streamed
    return _open_embodiedocc(src, None if occscannet_root is None else Path(occscannet_root))


def _numeric_stems(folder: Path, suffix: str) -> list[str]:
    stems = [p.stem for p in folder.glob(f"*{suffix}") if _DIGITS.match(p.stem)]
    return sorted(stems, key=int)


def _depth_presence(refs: list[_FrameRef], where: Path) -> bool:
    """True when every frame has its depth file, False when none has; SourceError in between."""
    have = [r.depth_path is not None and r.depth_path.is_file() for r in refs]
    if not any(have):
        return False
    if not all(have):
        missing = [str(r.depth_path) for r, h in zip(refs, have, strict=True) if not h]
        raise SourceError(
            f"{where}: {len(missing)} of {len(refs)} frames have no depth image, e.g. {missing[:3]}; "
            "expected a depth PNG for every frame or for none"
        )
    return True


def _open_posed_images(src: Path) -> Sequence:
    stems = _numeric_stems(src, ".jpg")
    k_color_file = next((src / n for n in ("intrinsic_color.txt", "intrinsic.txt") if (src / n).is_file()), None)
    if k_color_file is None:
        hint = ""
        gathered = src.parent.parent / "gathered_data" / src.name
        if src.parent.name == "posed_images" and gathered.is_dir():
            hint = f" (this scene has Occ-ScanNet pkls: pass {gathered})"
        raise SourceError(
            f"{src}: posed_images folder without intrinsics: expected {src / 'intrinsic.txt'} or "
            f"{src / 'intrinsic_color.txt'}{hint}"
        )
    K_color = _intrinsics_3x3(_read_matrix_txt(k_color_file, None, "intrinsics"), str(k_color_file))
    K_depth = _optional_intrinsics(src / "intrinsic_depth.txt")
    refs = _pose_txt_refs(stems, src, src, src)
    has_depth = _depth_presence(refs, src)
    return Sequence(src, "posed_images", src.name, refs, K_color, K_depth, has_depth)


def _optional_intrinsics(path: Path) -> np.ndarray | None:
    """``[3, 3]`` intrinsics from ``path``, or None when the file does not exist."""
    return _intrinsics_3x3(_read_matrix_txt(path, None, "intrinsics"), str(path)) if path.is_file() else None


def _pose_txt_refs(stems: list[str], color_dir: Path, depth_dir: Path, pose_dir: Path) -> list[_FrameRef]:
    """Frame references ``<stem>.jpg`` / ``<stem>.png`` / ``<stem>.txt``; a missing pose is a SourceError."""
    refs = []
    for s in stems:
        pose = pose_dir / f"{s}.txt"
        if not pose.is_file():
            raise SourceError(f"{pose}: missing camera-to-world pose for colour image {color_dir / (s + '.jpg')}")
        refs.append(_FrameRef(s, color_dir / f"{s}.jpg", depth_dir / f"{s}.png", pose_txt=pose))
    return refs


def _open_sensreader(src: Path) -> Sequence:
    color, depth, pose, intr = src / "color", src / "depth", src / "pose", src / "intrinsic"
    stems = _numeric_stems(color, ".jpg")
    if not stems:
        raise SourceError(f"{color}: SensReader export without colour images: expected {color}/<i>.jpg")
    k_file = intr / "intrinsic_color.txt"
    if not k_file.is_file():
        raise SourceError(f"{k_file}: missing colour intrinsics of the SensReader export {src}")
    K_color = _intrinsics_3x3(_read_matrix_txt(k_file, None, "intrinsics"), str(k_file))
    K_depth = _optional_intrinsics(intr / "intrinsic_depth.txt")
    refs = _pose_txt_refs(stems, color, depth, pose)
    has_depth = _depth_presence(refs, src)
    scene = src.name
    E_color, E_depth = (intr / f"extrinsic_{s}.txt" for s in ("color", "depth"))
    T_cd = None
    if E_color.is_file() or E_depth.is_file():
        T_cd = T_color_depth_from_extrinsics(*(_read_matrix_txt(f, (4, 4), "extrinsics") if f.is_file() else np.eye(4) for f in (E_color, E_depth)), where=str(intr))
    seq = Sequence(src, "sensreader", scene, refs, K_color, K_depth, has_depth, T_color_depth=T_cd)
    return seq


def T_color_depth_from_extrinsics(extrinsic_color: np.ndarray, extrinsic_depth: np.ndarray, where: str = "extrinsics") -> np.ndarray:
    """ScanNet's ``extrinsic_color`` / ``extrinsic_depth`` (``[4, 4]`` each: the sensor's frame in
    the rig's, ``T_rig_sensor``; identity in the released scans) -> ``T_color_depth [4, 4]``
    (depth optical -> colour optical) ``= inv(E_color) @ E_depth``. A missing file counts as the
    identity; ``SourceError`` when a matrix is not rigid or not finite."""
    for name, E in (("extrinsic_color", extrinsic_color), ("extrinsic_depth", extrinsic_depth)):
        if not np.isfinite(E).all():
            raise SourceError(f"{where}: {name}: expected a finite 4x4 matrix, got {np.asarray(E).tolist()}")
        _check_rigid(np.asarray(E, dtype=np.float64), f"{where}: {name}")
    return np.linalg.inv(np.asarray(extrinsic_color, dtype=np.float64)) @ np.asarray(extrinsic_depth, dtype=np.float64)


def _occ_frame_ref(root: Path, scene: str, frame_id: str, rgb_hint: Path | None, gt_path: Path | None) -> _FrameRef:
    """Frame of an Occ-ScanNet scene: the per-frame pkl plus its conventional image paths."""
    pkl = root / "gathered_data" / scene / f"{frame_id}.pkl"
    rgb = rgb_hint if rgb_hint is not None and rgb_hint.is_file() else root / "posed_images" / scene / f"{frame_id}.jpg"
    if not rgb.is_file():
        rgb = None  # fall back to the pkl's ``img`` field when loading
    depth = rgb.with_suffix(".png") if rgb is not None else None
    return _FrameRef(frame_id, rgb, depth, pkl=pkl, gt_path=gt_path or pkl)


def _pkl_depth_presence(refs: list[_FrameRef], where: Path) -> bool:
    """Depth presence for pkl layouts: conventional PNG beside the JPEG, else the pkl's depth_gt."""
    if all(r.rgb_path is not None for r in refs):
        return _depth_presence(refs, where)
    first = refs[0]
    assert first.pkl is not None
    d = _load_pkl(first.pkl).get("depth_gt")
    return d is not None


def _open_occscannet(src: Path) -> Sequence:
    root, scene = src.parent.parent, src.name
    stems = _numeric_stems(src, ".pkl")
    if not stems:
        raise SourceError(f"{src}: Occ-ScanNet scene without per-frame pkls: expected {src}/NNNNN.pkl")
    refs = [_occ_frame_ref(root, scene, s, None, None) for s in stems]
    has_depth = _pkl_depth_presence(refs, src)
    gt = {"kind": "occscannet_frames", "dir": str(src.resolve()), "label_key": "target_1_4"}
    return Sequence(src, "occscannet", scene, refs, has_depth=has_depth, gt=gt)


def _open_embodiedocc(src: Path, occscannet_root: Path | None) -> Sequence:
    root, scene = src.parent.parent, src.stem
    pkg = _load_pkl(src)
    paths = _pkl_field(pkg, "valid_img_paths", src)
    if not isinstance(paths, (list, tuple)) or not paths:
        raise SourceError(f"{src}: valid_img_paths: expected a non-empty list of image paths, got {type(paths).__name__}")
    candidates = [root] + ([occscannet_root] if occscannet_root is not None else []) + [root.parent / "occscannet"]
    occ_roots = [c for c in candidates if (c / "gathered_data" / scene).is_dir()]
    if not occ_roots:
        raise SourceError(
            f"{src}: cannot find the Occ-ScanNet per-frame pkls of scene {scene}: expected "
            f"gathered_data/{scene}/ under one of {[str(c) for c in candidates]} "
            "(pass occscannet_root= / --occscannet-root)"
        )
    occ_root = occ_roots[0]

    def frame_number(p: Any) -> int:
        stem = Path(str(p)).stem
        if not _DIGITS.match(stem):
            raise SourceError(f"{src}: valid_img_paths: expected NNNNN.jpg file names, got {p!r}")
        return int(stem)

    streme = root / "streme_occ_new_package"
    frames_dir = None
    refs = []
    for p in sorted(paths, key=frame_number):
        frame_id = Path(str(p)).stem
        rgb_hint = _resolve_recorded_or_none(str(p), [occ_root, root])
        gt_path = None
        for phase in ("train", "val", "test"):
            f = streme / phase / f"{scene}_{frame_id}_new.pkl"
            if f.is_file():
                gt_path, frames_dir = f, f.parent
                break
        refs.append(_occ_frame_ref(occ_root, scene, frame_id, rgb_hint, gt_path))
    missing = [str(r.pkl) for r in refs if r.pkl is None or not r.pkl.is_file()]
    if missing:
        raise SourceError(f"{src}: {len(missing)} frames of valid_img_paths have no per-frame pkl, e.g. {missing[:3]}")
    has_depth = _pkl_depth_presence(refs, src)
    gt = {
        "kind": "embodiedocc_global",
        "global_pkl": str(src.resolve()),
        "frames_dir": None if frames_dir is None else str(frames_dir.resolve()),
        "occscannet_root": str(occ_root.resolve()),
    }
    seq = Sequence(src, "embodiedocc", scene, refs, has_depth=has_depth, gt=gt)
    return seq


# ----------------------------------------------------------------------------------------------
# File readers
# ----------------------------------------------------------------------------------------------
def read_rgb(path: Path) -> np.ndarray:
    """``[H, W, 3] uint8`` RGB of an image file; ``SourceError`` naming ``path`` on failure."""
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise SourceError(f"{path}: colour image does not exist")
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    except (OSError, UnidentifiedImageError, ValueError) as err:
        raise SourceError(f"{path}: cannot read colour image: {err}") from err


def read_depth_mm(path: Path) -> np.ndarray:
    """``[H, W] uint16`` millimetres of a 16-bit PNG; ``SourceError`` naming ``path`` on failure."""
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise SourceError(f"{path}: depth image does not exist")
    try:
        with Image.open(path) as im:
            mode = im.mode
            arr = np.asarray(im)
    except (OSError, UnidentifiedImageError, ValueError) as err:
        raise SourceError(f"{path}: cannot read depth image: {err}") from err
    if mode.startswith("I;16"):
        return arr.astype("<u2", copy=True)
    if mode == "I":
        if arr.size and (arr.min() < 0 or arr.max() > 65535):
            raise SourceError(f"{path}: depth: expected 16-bit millimetres in [0, 65535], got [{arr.min()}, {arr.max()}]")
        return arr.astype("<u2")
    raise SourceError(f"{path}: depth: expected a 16-bit single-channel PNG in millimetres, got PIL mode {mode!r}")


def _read_matrix_txt(path: Path, shape: tuple[int, int] | None, what: str) -> np.ndarray:
    if not path.is_file():
        raise SourceError(f"{path}: {what} file does not exist")
    try:
        m = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as err:
        raise SourceError(f"{path}: cannot parse {what} as a whitespace-separated matrix: {err}") from err
    return _matrix(m, shape, f"{path}: {what}")


def _matrix(value: Any, shape: tuple[int, int] | None, where: str) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise SourceError(f"{where}: expected a numeric matrix, got {type(value).__name__}") from err
    if shape is not None and m.shape != shape:
        raise SourceError(f"{where}: expected shape {list(shape)}, got {list(m.shape)}")
    if shape is None and m.shape not in ((3, 3), (4, 4), (3, 4)):
        raise SourceError(f"{where}: expected a 3x3, 3x4 or 4x4 intrinsics matrix, got shape {list(m.shape)}")
    return m


def _intrinsics_3x3(m: np.ndarray, where: str) -> np.ndarray:
    K = np.array(m[:3, :3], dtype=np.float64)
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise SourceError(f"{where}: intrinsics: expected finite fx > 0 and fy > 0, got {K.tolist()}")
    return K


def _check_rigid(T: np.ndarray, where: str) -> None:
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > _ROTATION_TOL or np.linalg.det(R) <= 0 or not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
        raise SourceError(
            f"{where}: pose: expected a rigid camera-to-world transform (orthonormal R with det +1, "
            f"last row 0 0 0 1), got |R^T R - I| = {err:.2e}, det = {np.linalg.det(R):.4f}, last row {T[3].tolist()}"
        )


def _load_pkl(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise SourceError(f"{path}: pkl file does not exist")
    try:
        with path.open("rb") as f:
            data = pickle.load(f)
    except Exception as err:  # pickle raises many types (UnpicklingError, EOFError, ImportError, ...)
        raise SourceError(f"{path}: cannot unpickle: {type(err).__name__}: {err}") from err
    if not isinstance(data, dict):
        raise SourceError(f"{path}: expected a pickled dict, got {type(data).__name__}")
    return data


def _pkl_field(data: dict[str, Any], key: str, path: Path) -> Any:
    if key not in data:
        raise SourceError(f"{path}: missing field {key!r}; fields present: {sorted(map(str, data))}")
    return data[key]


def _roots_of(pkl: Path) -> list[Path]:
    """Dataset roots a recorded path in ``<root>/gathered_data/<scene>/NNNNN.pkl`` may be relative to."""
    return [pkl.parent.parent.parent]


def _resolve_recorded_or_none(recorded: str, roots: list[Path]) -> Path | None:
    p = Path(recorded)
    if p.is_absolute() and p.is_file():
        return p
    for r in roots:
        if not p.is_absolute() and (r / p).is_file():
            return r / p
        if "posed_images" in p.parts:
            tail = Path(*p.parts[p.parts.index("posed_images"):])
            if (r / tail).is_file():
                return r / tail
    return None


def _resolve_recorded(recorded: Any, roots: list[Path], where: str) -> Path:
    if not isinstance(recorded, (str, Path)):
        raise SourceError(f"{where}: expected a file path, got {type(recorded).__name__}")
    found = _resolve_recorded_or_none(str(recorded), roots)
    if found is None:
        raise SourceError(f"{where}: file {recorded!s} not found (also looked under {[str(r) for r in roots]})")
    return found
