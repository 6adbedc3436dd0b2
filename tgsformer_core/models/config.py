"""Typed configuration of the TGSFormer network: one dataclass per component.

Every field is documented right under it. ``TGSFormerConfig`` nests all of them; presets live in
``tgsformer_core/models/presets/<name>.yaml`` and are read by :func:`load_preset`. YAML / dict loading
rejects unknown keys (naming the key and its section) and validates every value, raising
``ValueError`` with the field, the expected and the actual value.

Where the paper is silent, defaults follow SplatSSC / GaussianFormer / EmbodiedOcc and the field
docstring says so.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from tgsformer_core.checks import check_number, check_positive
from tgsformer_core.errors import ConfigError

PRESET_DIR = Path(__file__).resolve().parent / "presets"
"""Folder of the built-in presets (``paper.yaml``, ``tiny.yaml``)."""


def _choice(owner: str, name: str, value: Any, allowed: tuple) -> None:
    if value not in allowed:
        raise ConfigError(f"{owner}.{name}: expected one of {list(allowed)}, got {value!r}")


def _positive(owner: str, name: str, value: Any, allow_zero: bool = False) -> None:
    try:
        check_positive(f"{owner}.{name}", value, allow_zero=allow_zero, error=ConfigError)
    except TypeError as err:  # configs come from YAML: a wrong type is a config error too
        raise ConfigError(str(err)) from err


def _int_tuple(owner: str, name: str, value: Any, length: int | None = None) -> tuple[int, ...]:
    try:
        t = tuple(int(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{owner}.{name}: expected a sequence of ints, got {value!r}") from None
    if any(int(v) != v for v in value) or any(v <= 0 for v in t) or (length is not None and len(t) != length):
        want = f"{length} positive ints" if length else "positive ints"
        raise ConfigError(f"{owner}.{name}: expected {want}, got {value!r}")
    return t


# --------------------------------------------------------------------------------------------
# components
# --------------------------------------------------------------------------------------------
@dataclass
class ImageEncoderConfig:
    """Image backbone + FPN neck producing 4 feature maps of ``embed_dim`` channels."""

    backbone: Literal["efficientnet", "simple_cnn"] = "efficientnet"
    """'efficientnet': transformers ``EfficientNetModel`` built offline from an
    ``EfficientNetConfig`` (paper: B7); 'simple_cnn': a small pure-torch conv net (tiny preset:
    measured ~100x faster than EfficientNet at 240x320 on 2 CPU threads)."""
    width_coefficient: float = 2.0
    """EfficientNet width multiplier (B7: 2.0)."""
    depth_coefficient: float = 3.1
    """EfficientNet depth multiplier (B7: 3.1)."""
    drop_connect_rate: float = 0.2
    """EfficientNet stochastic-depth rate (transformers default for B7)."""
    cnn_channels: tuple[int, ...] = (16, 24, 32, 48, 64)
    """simple_cnn widths: stem (stride 2), then the stages at strides 4, 8, 16, 32."""
    pretrained_path: str | None = None
    """Local ``*.safetensors`` with backbone weights (transformers EfficientNetModel key names,
    an ``efficientnet.`` prefix is stripped); None = random init. Never downloaded."""
    lr_mult: float = 0.1
    """Learning-rate multiplier of the backbone (paper: 0.1; the neck uses the base lr)."""
    normalize_imagenet: bool = True
    """Standardise RGB with the ImageNet mean / std before the backbone."""
    geometric_channels: bool = False
    """Issue 24, not in the paper: feed the backbone, beside RGB, per-pixel geometry from the
    depth image and the pose (:func:`~tgsformer_core.models.geometric_input.geometric_image`:
    valid, depth, height above the floor, height below the camera, the normal's up component),
    so its convolutions can read shape where colour says nothing of the class. ``simple_cnn``
    with sensor depth only; the floor is ``lifter.floor_z_m``. Off in every preset; a checkpoint
    without it gains a zero-initialised geometry stem (outputs unchanged until trained), which
    trains at ``lr x`` the trainer's ``geometry_lr_mult``."""

    def __post_init__(self) -> None:
        o = "ImageEncoderConfig"
        _choice(o, "backbone", self.backbone, ("efficientnet", "simple_cnn"))
        for n in ("width_coefficient", "depth_coefficient", "lr_mult"):
            _positive(o, n, getattr(self, n), allow_zero=n == "lr_mult")
        _positive(o, "drop_connect_rate", self.drop_connect_rate, allow_zero=True)
        self.cnn_channels = _int_tuple(o, "cnn_channels", self.cnn_channels, 5)
        if not isinstance(self.geometric_channels, bool):
            raise ConfigError(f"{o}.geometric_channels: expected a bool, got {self.geometric_channels!r}")
        if self.geometric_channels and self.backbone != "simple_cnn":
            raise ConfigError(f"{o}.geometric_channels: needs backbone 'simple_cnn' (a pretrained EfficientNet stem takes RGB only), got {self.backbone!r}")
        if self.pretrained_path is not None and not str(self.pretrained_path).endswith(".safetensors"):
            raise ConfigError(f"{o}.pretrained_path: expected a local *.safetensors path or None, got {self.pretrained_path!r}")


@dataclass
class DepthPriorConfig:
    """Where the metric depth ``I_d`` and the depth features ``F_d`` come from."""

    source: Literal["sensor", "depth_anything"] = "depth_anything"
    """'depth_anything': frozen Depth-Anything-V2 metric (paper); 'sensor': the frame's depth
    image (metres, 0 / NaN invalid) plus a small trainable RGB-D conv encoder for ``F_d``."""
    local_path: str | None = None
    """Folder with a transformers ``config.json`` + ``model.safetensors`` of a
    ``DepthAnythingForDepthEstimation`` (loaded with ``local_files_only``); None = built from the
    fields below with random weights."""
    vit_hidden_size: int = 768
    """DINOv2 width (ViT-B: 768)."""
    vit_num_heads: int = 12
    """DINOv2 attention heads (ViT-B: 12)."""
    vit_num_layers: int = 12
    """DINOv2 depth (ViT-B: 12)."""
    vit_out_indices: tuple[int, ...] = (3, 6, 9, 12)
    """DINOv2 layers fed to the DPT neck (Depth-Anything-V2 ViT-B: 3, 6, 9, 12)."""
    neck_hidden_sizes: tuple[int, ...] = (96, 192, 384, 768)
    """DPT reassemble widths (ViT-B: 96, 192, 384, 768)."""
    fusion_hidden_size: int = 128
    """DPT fusion width = channels of ``F_d`` for the Depth-Anything source (ViT-B: 128)."""
    max_depth_m: float = 20.0
    """Metric head range (Depth-Anything-V2 metric indoor: 20 m)."""
    input_hw: tuple[int, int] | None = None
    """Depth-Anything input size (multiples of 14); None = the image size floored to 14."""
    sensor_feature_channels: int = 32
    """'sensor': channels of ``F_d`` from the RGB-D encoder."""
    sensor_depth_scale_m: float = 5.0
    """'sensor': depth is divided by this before the RGB-D encoder."""

    def __post_init__(self) -> None:
        o = "DepthPriorConfig"
        _choice(o, "source", self.source, ("sensor", "depth_anything"))
        for n in ("vit_hidden_size", "vit_num_heads", "vit_num_layers", "fusion_hidden_size", "sensor_feature_channels"):
            if not isinstance(getattr(self, n), int) or getattr(self, n) <= 0:
                raise ConfigError(f"{o}.{n}: expected a positive int, got {getattr(self, n)!r}")
        self.vit_out_indices = _int_tuple(o, "vit_out_indices", self.vit_out_indices)
        self.neck_hidden_sizes = _int_tuple(o, "neck_hidden_sizes", self.neck_hidden_sizes, len(self.vit_out_indices))
        _positive(o, "max_depth_m", self.max_depth_m)
        _positive(o, "sensor_depth_scale_m", self.sensor_depth_scale_m)
        if self.input_hw is not None:
            self.input_hw = _int_tuple(o, "input_hw", self.input_hw, 2)
            if any(v % 14 for v in self.input_hw):
                raise ConfigError(f"{o}.input_hw: expected multiples of 14 (ViT patch), got {self.input_hw}")
        if max(self.vit_out_indices) > self.vit_num_layers:
            raise ConfigError(f"{o}.vit_out_indices: expected <= vit_num_layers={self.vit_num_layers}, got {self.vit_out_indices}")


@dataclass
class LifterConfig:
    """Gaussian lifter (paper 3.2): depth sampled on a uniform grid, back-projected with ``K``."""

    grid_hw: tuple[int, int] = (30, 40)
    """Sampling grid rows x columns (paper / SplatSSC: 30 x 40 = 1,200 Gaussians at most); the
    image size must be divisible by it. One sample per cell: the cell-centre pixel, or the
    valid pixel of the cell nearest to it; cells with no valid depth are dropped."""
    min_depth_m: float = 0.1
    """Depth samples below this are invalid."""
    max_depth_m: float = 10.0
    """Depth samples above this are invalid (indoor scenes)."""
    scale_min_m: float = 0.01
    """Lower bound of the sigmoid scale activation (SplatSSC: 0.01 m)."""
    scale_max_m: float = 0.16
    """Upper bound of the sigmoid scale activation (SplatSSC: 0.16 m)."""
    init_scale_logit: float = 0.0
    """Initial scale logit on every axis (0 -> 0.085 m with the default bounds)."""
    init_opacity_logit: float = 0.0
    """Initial opacity logit (0 -> 0.5)."""
    init_sem_std: float = 0.0
    """Std of the random initial semantic logits (0: zeros, a uniform class distribution)."""
    geometric_input: bool = False
    """Issue 24, not in the paper: add gravity-aligned geometry of each lifted pixel to its
    initial embedding (:mod:`~tgsformer_core.models.geometric_input`: height above the floor,
    height below the camera, the world surface normal from the depth map), so semantics can be
    read from shape and not only from colour. It assumes the world frame's z axis points up and
    the floor lies at ``floor_z_m``. Off in every preset; a checkpoint without it gains a
    zero-initialised branch (outputs unchanged until trained)."""
    floor_z_m: float = 0.0
    """World z of the floor (metres), the reference of the geometric input's height (0 in
    Occ-ScanNet and our generator; the node's ``floor_z_m`` parameter sets it for a map frame
    whose origin is not on the floor). Unused without ``geometric_input``."""

    def __post_init__(self) -> None:
        o = "LifterConfig"
        self.geometric_input = bool(self.geometric_input)
        self.floor_z_m = check_number(f"{o}.floor_z_m", self.floor_z_m, error=ConfigError)
        self.grid_hw = _int_tuple(o, "grid_hw", self.grid_hw, 2)
        for n in ("min_depth_m", "max_depth_m", "scale_min_m", "scale_max_m"):
            _positive(o, n, getattr(self, n))
        _positive(o, "init_sem_std", self.init_sem_std, allow_zero=True)
        if self.max_depth_m <= self.min_depth_m:
            raise ConfigError(f"{o}.max_depth_m: expected > min_depth_m={self.min_depth_m}, got {self.max_depth_m}")
        if self.scale_max_m <= self.scale_min_m:
            raise ConfigError(f"{o}.scale_max_m: expected > scale_min_m={self.scale_min_m}, got {self.scale_max_m}")


@dataclass
class EncoderBlockConfig:
    """Gaussian encoder (GSE) blocks, GaussianFormer style (the paper is silent on the details)."""

    n_blocks: int = 2
    """Number of GSE blocks (outputs 'gse1'..'gse{n}'). The paper's text does not state it; its
    Table 3 ("supervising the outputs of the GSE (0, 1) and DTE (2)") names two GSE outputs, so 2
    (paper stage 0 = 'gse1', stage 1 = 'gse2')."""
    sparse_voxel_m: float = 0.12
    """Self-encoding: voxel edge (camera-frame voxelisation) of the 27-neighbour sparse conv.
    At 3 m a 30x40 lifter grid on a 640-px image spaces samples ~0.08 m apart."""
    n_learned_points: int = 6
    """Deformable aggregation: learned keypoints added to the 7 fixed ones."""
    fixed_point_scale: float = 0.45
    """Fixed keypoints: centre and +- this many scales along each Gaussian axis (GaussianFormer)."""
    learned_offset_max: float = 1.5
    """Learned keypoint offsets are ``tanh``-bounded to this many scales per Gaussian axis."""
    n_weight_groups: int = 4
    """Channel groups with their own softmax weights over levels x points."""
    ffn_ratio: int = 2
    """FFN hidden width = ratio x embed (paper: 96-192-96)."""
    max_mean_delta_m: float = 0.2
    """Refinement: per-block mean update is ``max_mean_delta_m * tanh(.)`` per axis (metres)."""
    dropout: float = 0.0
    """Dropout in the FFN."""

    def __post_init__(self) -> None:
        o = "EncoderBlockConfig"
        for n in ("n_blocks", "n_weight_groups", "ffn_ratio"):
            if not isinstance(getattr(self, n), int) or getattr(self, n) <= 0:
                raise ConfigError(f"{o}.{n}: expected a positive int, got {getattr(self, n)!r}")
        if not isinstance(self.n_learned_points, int) or self.n_learned_points < 0:
            raise ConfigError(f"{o}.n_learned_points: expected an int >= 0, got {self.n_learned_points!r}")
        for n in ("sparse_voxel_m", "fixed_point_scale", "learned_offset_max", "max_mean_delta_m"):
            _positive(o, n, getattr(self, n))
        if not 0 <= self.dropout < 1:
            raise ConfigError(f"{o}.dropout: expected 0 <= dropout < 1, got {self.dropout!r}")


@dataclass
class TemporalConfig:
    """Dual Temporal Encoder (DTE) with Confidence-aware Cross Attention (CCA), paper 3.3."""

    mode: Literal["none", "single", "dual"] = "dual"
    """'none': no DTE (the 'dte' stage is the last GSE output after CAVF); 'single': only the
    current Gaussians query the history (history passes through unrefined); 'dual': both streams
    (paper). Monocular / empty history: one-stream self-attention in both 'single' and 'dual'."""
    modulation: Literal["none", "q", "a", "v", "v+a"] = "v+a"
    """Where confidence modulates CCA (paper table 6a): 'q' query ``Q * C_query``; 'a' head-concat
    output ``* C_query`` before ``W_o``; 'v' value ``V * C_source``; 'v+a' both (paper)."""
    n_heads: int = 8
    """Attention heads (embed_dim must be divisible)."""
    confidence_transform: Literal["power", "sharp_sigmoid"] = "power"
    """Entropy-to-confidence mapping used by CCA (paper: power)."""
    confidence_p: float = 3.0
    """Power-transform sharpness used by CCA (paper: 3)."""
    confidence_h_max: float = 3.0
    """Entropy mapped to zero confidence in CCA (paper supplementary: 3). The entropy is in
    **nats** (natural log, :func:`~tgsformer_core.geometry.confidence.semantic_entropy`); the
    largest entropy of 11 semantic classes is ln 11 = 2.40 nats < 3, so the clip never binds and
    ``C_sem = (1 - H / 3)^p`` stays above ``(1 - 2.40 / 3)^3 = 0.008``: even a uniform Gaussian
    keeps a little weight. In bits (log2 11 = 3.46) the clip would bind; the paper does not name
    the unit, nats is the natural reading of its Shannon entropy and what the code uses."""
    image_aggregation: bool = True
    """The temporal encoder keeps the GSE's deformable image aggregation (history Gaussians see
    the current image too). The paper says the DTE "augments the standard GSE structure" and then
    names only "an FFN and a refinement module" after CCA; False gives that lighter reading
    (about half the DTE cost on CPU)."""
    max_attention_pairs: int = 2**24
    """Queries are processed in chunks so that ``chunk x keys`` stays below this."""
    stage2_lr_mult: float = 0.1
    """Stage-2 learning-rate multiplier of the DTE parameters (paper: 0.1)."""

    def __post_init__(self) -> None:
        o = "TemporalConfig"
        _choice(o, "mode", self.mode, ("none", "single", "dual"))
        _choice(o, "modulation", self.modulation, ("none", "q", "a", "v", "v+a"))
        _choice(o, "confidence_transform", self.confidence_transform, ("power", "sharp_sigmoid"))
        for n in ("n_heads", "max_attention_pairs"):
            if not isinstance(getattr(self, n), int) or getattr(self, n) <= 0:
                raise ConfigError(f"{o}.{n}: expected a positive int, got {getattr(self, n)!r}")
        for n in ("confidence_p", "confidence_h_max", "stage2_lr_mult"):
            _positive(o, n, getattr(self, n))


@dataclass
class FusionConfig:
    """Confidence-aware Voxel Fusion (CAVF), paper 3.3 (eqs. 16-17)."""

    enabled: bool = True
    """Fuse the final set per voxel (variants 'tgsformer_c' and 'no_cavf' switch it off)."""
    voxel_size_m: float = 0.12
    """World-anchored fusion voxel edge (paper: 0.12 m)."""
    temperature: float = 0.2
    """Softmax temperature over confidences (paper: 0.2)."""
    p: float = 3.0
    """Power-transform sharpness of the CAVF confidence (paper: 3)."""
    h_max: float = 3.0
    """Entropy mapped to zero CAVF confidence (paper supplementary: "H_max ... set to 3.0"), in
    nats: never clips for 11 classes (ln 11 = 2.40 < 3), see ``TemporalConfig.confidence_h_max``."""
    confidence_transform: Literal["power", "sharp_sigmoid"] = "power"
    """Entropy-to-confidence mapping used by CAVF (paper: power; supplementary: sharp sigmoid)."""
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """World corner of fusion voxel (0, 0, 0)."""

    def __post_init__(self) -> None:
        o = "FusionConfig"
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"{o}.enabled: expected a bool, got {self.enabled!r}")
        for n in ("voxel_size_m", "temperature", "p", "h_max"):
            _positive(o, n, getattr(self, n))
        _choice(o, "confidence_transform", self.confidence_transform, ("power", "sharp_sigmoid"))
        try:
            self.origin_m = tuple(float(v) for v in self.origin_m)
        except (TypeError, ValueError):
            raise ConfigError(f"{o}.origin_m: expected 3 numbers, got {self.origin_m!r}") from None
        if len(self.origin_m) != 3:
            raise ConfigError(f"{o}.origin_m: expected 3 numbers, got {self.origin_m!r}")


@dataclass
class MemoryConfig:
    """Global Gaussian memory queries (paper 3.3); fusion parameters come from ``FusionConfig``."""

    near_m: float = 0.05
    """Field-of-view query: nearest depth (camera z, metres) of retrieved history."""
    far_m: float = 10.0
    """Field-of-view query: farthest depth (camera z, metres) of retrieved history."""
    cell_size_m: float = 1.0
    """Edge of the memory's spatial-hash cells used to cull the FOV query."""

    def __post_init__(self) -> None:
        for n in ("near_m", "far_m", "cell_size_m"):
            _positive("MemoryConfig", n, getattr(self, n))
        if self.far_m <= self.near_m:
            raise ConfigError(f"MemoryConfig.far_m: expected > near_m={self.near_m}, got {self.far_m}")


@dataclass
class SplatConfig:
    """Gaussian-to-voxel splatting."""

    radius_sigma: float = 3.0
    """Mahalanobis cut-off of a Gaussian's support (EmbodiedOcc: 3)."""

    def __post_init__(self) -> None:
        _positive("SplatConfig", "radius_sigma", self.radius_sigma)


VARIANTS = ("tgsformer", "tgsformer_c", "no_cavf", "no_temporal")


@dataclass
class TGSFormerConfig:
    """The whole network."""

    variant: Literal["tgsformer", "tgsformer_c", "no_cavf", "no_temporal"] = "tgsformer"
    """'tgsformer' full model; 'tgsformer_c' concatenation baseline (no DTE, no CAVF, memory
    keeps every primitive); 'no_cavf' DTE but every primitive kept; 'no_temporal' no DTE
    interaction with the history (monocular DTE), memory by CAVF of local with stored."""
    image_hw: tuple[int, int] = (480, 640)
    """Network input rows x columns (frames must already have this size)."""
    embed_dim: int = 96
    """Gaussian embedding / image-feature width (paper: 96)."""
    n_classes: int = 12
    """Classes including empty (Occ-ScanNet: 12; the Gaussians carry n_classes - 1 logits)."""
    image_encoder: ImageEncoderConfig = field(default_factory=ImageEncoderConfig)
    """Backbone + neck."""
    depth_prior: DepthPriorConfig = field(default_factory=DepthPriorConfig)
    """Depth source and depth features."""
    lifter: LifterConfig = field(default_factory=LifterConfig)
    """Gaussian lifter."""
    encoder_block: EncoderBlockConfig = field(default_factory=EncoderBlockConfig)
    """GSE blocks."""
    temporal: TemporalConfig = field(default_factory=TemporalConfig)
    """DTE / CCA."""
    fusion: FusionConfig = field(default_factory=FusionConfig)
    """CAVF."""
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    """Memory queries."""
    splat: SplatConfig = field(default_factory=SplatConfig)
    """Splatting."""
    allow_random_weights: bool = False
    """Build the pretrained parts (EfficientNet backbone without ``image_encoder.pretrained_path``,
    Depth-Anything-V2 without ``depth_prior.local_path``) with random weights. Off: building such a
    model fails naming the missing path (a random frozen depth network makes lifting meaningless
    and no training can fix it). Tests and benchmarks of the architecture set it."""

    def random_pretrained_parts(self) -> list[str]:
        """Config keys of the pretrained parts that have no local weights (empty = none)."""
        out = []
        if self.image_encoder.backbone == "efficientnet" and not self.image_encoder.pretrained_path:
            out.append("image_encoder.pretrained_path")
        if self.depth_prior.source == "depth_anything" and not self.depth_prior.local_path:
            out.append("depth_prior.local_path")
        return out

    def check_pretrained_weights(self) -> None:
        """Raise :class:`ConfigError` if a pretrained part would be random and
        ``allow_random_weights`` is off (see there)."""
        missing = self.random_pretrained_parts()
        if missing and not self.allow_random_weights:
            what = {
                "image_encoder.pretrained_path": "EfficientNet-B7 backbone weights (a local *.safetensors)",
                "depth_prior.local_path": "Depth-Anything-V2 metric weights (a local folder with config.json + model.safetensors)",
            }
            lines = "; ".join(f"{k} is null (expected the {what[k]})" for k in missing)
            raise ConfigError(
                f"TGSFormerConfig: pretrained parts would get random weights: {lines}. Set them "
                f"(--set {missing[0]}=/path/...), or set allow_random_weights: true to build a random "
                f"model on purpose (tests, benchmarks of the architecture)."
            )

    def __post_init__(self) -> None:
        o = "TGSFormerConfig"
        if not isinstance(self.allow_random_weights, bool):
            raise ConfigError(f"{o}.allow_random_weights: expected a bool, got {self.allow_random_weights!r}")
        _choice(o, "variant", self.variant, VARIANTS)
        self.image_hw = _int_tuple(o, "image_hw", self.image_hw, 2)
        if not isinstance(self.embed_dim, int) or self.embed_dim <= 0:
            raise ConfigError(f"{o}.embed_dim: expected a positive int, got {self.embed_dim!r}")
        from tgsformer_core.classes import N_CLASSES

        if self.n_classes != N_CLASSES:
            raise ConfigError(f"{o}.n_classes: expected {N_CLASSES} (GaussianSet carries {N_CLASSES - 1} logits), got {self.n_classes!r}")
        for name, cls in _SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"{o}.{name}: expected a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        if self.image_encoder.geometric_channels and self.depth_prior.source != "sensor":
            raise ConfigError(f"ImageEncoderConfig.geometric_channels: needs depth_prior.source 'sensor' (the geometry comes from the depth image), got {self.depth_prior.source!r}")
        H, W = self.image_hw
        gh, gw = self.lifter.grid_hw
        if H % gh or W % gw:
            raise ConfigError(f"LifterConfig.grid_hw: expected divisors of image_hw={self.image_hw}, got {self.lifter.grid_hw}")
        if self.embed_dim % self.temporal.n_heads:
            raise ConfigError(f"TemporalConfig.n_heads: expected a divisor of embed_dim={self.embed_dim}, got {self.temporal.n_heads}")
        if self.embed_dim % self.encoder_block.n_weight_groups:
            raise ConfigError(f"EncoderBlockConfig.n_weight_groups: expected a divisor of embed_dim={self.embed_dim}, got {self.encoder_block.n_weight_groups}")

    # -- effective switches (variant is authoritative) ---------------------------------------
    @property
    def uses_dte(self) -> bool:
        """True when the network has a DTE (not for 'tgsformer_c' nor ``temporal.mode='none'``)."""
        return self.temporal.mode != "none" and self.variant != "tgsformer_c"

    @property
    def uses_floor(self) -> bool:
        """True when the network reads ``lifter.floor_z_m`` (the lifter's geometric input or the
        image encoder's geometric channels)."""
        return self.lifter.geometric_input or self.image_encoder.geometric_channels

    @property
    def uses_cavf(self) -> bool:
        """True when the final set is fused per voxel ('tgsformer' and 'no_temporal' with fusion on)."""
        return self.fusion.enabled and self.variant not in ("tgsformer_c", "no_cavf")


_SECTIONS: dict[str, type] = {
    "image_encoder": ImageEncoderConfig,
    "depth_prior": DepthPriorConfig,
    "lifter": LifterConfig,
    "encoder_block": EncoderBlockConfig,
    "temporal": TemporalConfig,
    "fusion": FusionConfig,
    "memory": MemoryConfig,
    "splat": SplatConfig,
}


# --------------------------------------------------------------------------------------------
# dict / YAML round trip
# --------------------------------------------------------------------------------------------
def _from_dict(cls: type, d: Mapping[str, Any], where: str) -> Any:
    if not isinstance(d, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    for k in d:
        if k not in names:
            raise ConfigError(f"{where}: unknown key {k!r} (known: {sorted(names)})")
    kw: dict[str, Any] = {}
    hints = typing.get_type_hints(cls)
    for k, v in d.items():
        sub = hints[k]
        if dataclasses.is_dataclass(sub):
            kw[k] = _from_dict(sub, v, f"{where}.{k}")
        elif isinstance(v, list):
            kw[k] = tuple(v)
        else:
            kw[k] = v
    try:
        return cls(**kw)
    except TypeError as e:  # e.g. a wrongly typed value that breaks a comparison
        raise ConfigError(f"{where}: {e}") from e


def config_from_dict(d: Mapping[str, Any]) -> TGSFormerConfig:
    """Build a config from nested dicts; missing keys take defaults, unknown keys are rejected."""
    return _from_dict(TGSFormerConfig, d, "TGSFormerConfig")


def config_to_dict(cfg: TGSFormerConfig) -> dict[str, Any]:
    """Nested plain dict (tuples as lists) of a config."""

    def conv(v: Any) -> Any:
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        return v

    return conv(dataclasses.asdict(cfg))


def config_from_yaml(path: str | Path) -> TGSFormerConfig:
    """Read a YAML config file (see :func:`config_from_dict`)."""
    with open(path, encoding="utf-8") as f:
        d = yaml.safe_load(f) or {}
    return config_from_dict(d)


def config_to_yaml(cfg: TGSFormerConfig, path: str | Path) -> None:
    """Write a config as YAML (read back by :func:`config_from_yaml`)."""
    with open(path, "w", encoding="utf-8") as f:
        yaml.safe_dump(config_to_dict(cfg), f, sort_keys=False)


def available_presets() -> list[str]:
    """Names of the built-in presets."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def load_preset(name: str) -> TGSFormerConfig:
    """The built-in preset ``tgsformer_core/models/presets/<name>.yaml`` ('paper' or 'tiny')."""
    path = PRESET_DIR / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"preset: expected one of {available_presets()}, got {name!r}")
    return config_from_yaml(path)


def apply_overrides(cfg: TGSFormerConfig, overrides: Mapping[str, Any]) -> TGSFormerConfig:
    """A new config with dotted-key overrides, e.g. ``{"temporal.mode": "single"}`` (validated)."""
    d = config_to_dict(cfg)
    for key, value in overrides.items():
        parts = key.split(".")
        node: Any = d
        for i, p in enumerate(parts):
            if not isinstance(node, dict) or p not in node:
                where = ".".join(parts[:i]) or "TGSFormerConfig"
                raise ConfigError(f"override {key!r}: unknown key {p!r} in {where}")
            if i == len(parts) - 1:
                if isinstance(node[p], dict):
                    raise ConfigError(f"override {key!r}: is a section; override its fields instead")
                node[p] = list(value) if isinstance(value, tuple) else value
            else:
                node = node[p]
    return config_from_dict(d)
