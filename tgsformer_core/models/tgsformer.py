"""The TGSFormer network (paper section 3): monocular prediction and one embodied step.

``forward_mono`` (stage 1, local SSC): image encoder, depth prior, lifter, ``n`` GSE blocks, DTE
in monocular mode (self-attention), CAVF. ``step`` (embodied): the same local prediction, then
the memory's field-of-view query, the DTE over local and retrieved primitives (dual stream),
CAVF over the union of both refined sets, and ``memory.update`` with the (detached) fused set.

Stage names: ``'gse1'..'gse{n}'`` are the GSE outputs; ``'dte'`` is the final set (the one that
is written to the memory): DTE output after CAVF, or whatever the variant makes of it (see
``TGSFormerConfig.variant`` / ``uses_dte`` / ``uses_cavf``). Probabilities are ``[X, Y, Z, 12]``
splats of a stage into a ``VoxelGrid`` (channel 0 empty).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from tgsformer_core.errors import InputError
from tgsformer_core.geometry.cavf import voxel_fusion
from tgsformer_core.geometry.confidence import primitive_confidence
from tgsformer_core.geometry.gaussians import GaussianSet, value_checks_are_deferred
from tgsformer_core.geometry.grid import VoxelGrid
from tgsformer_core.geometry.splat import splat_to_grid
from tgsformer_core.mapping.frame import Frame
from tgsformer_core.models.config import TGSFormerConfig
from tgsformer_core.models.depth_prior import DepthPrior
from tgsformer_core.models.encoder_block import CameraContext, GaussianEncoderBlock
from tgsformer_core.models.geometric_input import geometric_image
from tgsformer_core.models.image_encoder import GEOMETRY_STEM_PREFIX, ImageEncoder
from tgsformer_core.models.lifter import GaussianLifter, valid_depth_pixels
from tgsformer_core.models.temporal import DualTemporalEncoder


@dataclass
class MonoOutput:
    """``forward_mono`` result; lists run over the batch.

    Attributes:
        stages: per item, ``{'gse1'.., 'dte'}`` -> ``GaussianSet`` (world frame, features = embeddings).
        stage_probs: per item, the same keys -> ``[X, Y, Z, 12]`` probabilities, or None without grids.
        depth_m: ``[B, 1, H, W]`` the depth prior used by the lifter (metres, 0 invalid).
        timings_ms: wall time per stage (milliseconds, whole batch).
    """

    stages: list[dict[str, GaussianSet]]
    stage_probs: list[dict[str, Tensor]] | None
    depth_m: Tensor
    timings_ms: dict[str, float] = field(default_factory=dict)


@dataclass
class StepOutput:
    """``step`` result for one frame.

    Attributes:
        stages: ``{'gse1'.., 'dte'}`` -> ``GaussianSet``; ``'dte'`` is ``fused``.
        fused: the final set written to the memory (with gradient; the memory stores a detached copy).
        probs: ``[X, Y, Z, 12]`` splat of ``fused`` into the grid, or None without a grid.
        stage_probs: stage name -> ``[X, Y, Z, 12]`` (see ``step``'s ``all_stage_probs``); {} without a grid.
        n_local, n_retrieved, n_fused, n_memory: lifted, retrieved-from-memory, final and stored counts.
        timings_ms: milliseconds per stage ('encoder', 'depth', 'lifter', 'gse', 'memory_query',
            'dte', 'cavf', 'memory_update', 'splat', 'total').
    """

    stages: dict[str, GaussianSet]
    fused: GaussianSet
    probs: Tensor | None
    stage_probs: dict[str, Tensor]
    n_local: int
    n_retrieved: int
    n_fused: int
    n_memory: int
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def counts(self) -> dict[str, int]:
        return {"n_local": self.n_local, "n_retrieved": self.n_retrieved, "n_fused": self.n_fused, "n_memory": self.n_memory}


class _Timer:
    """Accumulates ``time.perf_counter`` laps into a dict of milliseconds."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self.t0 = self.t = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.ms[name] = self.ms.get(name, 0.0) + (now - self.t) * 1e3
        self.t = now

    def done(self) -> dict[str, float]:
        self.ms["total"] = (time.perf_counter() - self.t0) * 1e3
        return self.ms


def _grid_list(grids: list[VoxelGrid] | VoxelGrid | None, B: int) -> list[VoxelGrid | None]:
    if grids is None:
        return [None] * B
    if isinstance(grids, VoxelGrid):
        return [grids] * B
    grids = list(grids)
    if len(grids) != B or not all(isinstance(g, VoxelGrid) for g in grids):
        raise InputError(f"grids: expected a VoxelGrid or a list of {B} VoxelGrids, got {len(grids)} items")
    return grids


class TGSFormer(nn.Module):
    """TGSFormer built from a :class:`TGSFormerConfig`.

    Args:
        cfg: the network configuration.
        load_pretrained: load the local weights named in the config (backbone
            ``pretrained_path``, Depth-Anything ``local_path``); False builds random weights of the
            same architecture (used when a checkpoint supplies all weights).
    """

    def __init__(self, cfg: TGSFormerConfig, load_pretrained: bool = True) -> None:
        super().__init__()
        if not isinstance(cfg, TGSFormerConfig):
            raise TypeError(f"cfg: expected a TGSFormerConfig, got {type(cfg).__name__}")
        if load_pretrained:
            cfg.check_pretrained_weights()  # no silent random Depth-Anything / EfficientNet
        self.cfg = cfg
        E = cfg.embed_dim
        enc_cfg = cfg.image_encoder
        if not load_pretrained and enc_cfg.pretrained_path:
            from dataclasses import replace

            enc_cfg = replace(enc_cfg, pretrained_path=None)
        self.image_encoder = ImageEncoder(enc_cfg, E)
        self.depth_prior = DepthPrior(cfg.depth_prior, cfg.image_hw, load_pretrained)
        self.lifter = GaussianLifter(cfg.lifter, self.depth_prior.out_channels, E)
        self.gse = nn.ModuleList(GaussianEncoderBlock(E, cfg.encoder_block, cfg.lifter) for _ in range(cfg.encoder_block.n_blocks))
        self.dte = DualTemporalEncoder(E, cfg.temporal, cfg.encoder_block, cfg.lifter) if cfg.uses_dte else None
        self._stage = 1

    # -- building blocks ---------------------------------------------------------------------
    @property
    def stage_names(self) -> list[str]:
        """Stage keys in order, earliest first."""
        return [f"gse{i + 1}" for i in range(len(self.gse))] + ["dte"]

    def _check_frame(self, frame: Frame) -> None:
        if not isinstance(frame, Frame):
            raise TypeError(f"frame: expected a Frame, got {type(frame).__name__}")
        if frame.image_hw != tuple(self.cfg.image_hw):
            raise InputError(f"frame.image: expected H x W = {tuple(self.cfg.image_hw)} (cfg.image_hw), got {frame.image_hw}")

    def _local(self, frame: Frame, timer: _Timer) -> tuple[list[list[Tensor]], list[GaussianSet], Tensor]:
        """Image features, lifted Gaussians (per item) and the depth prior."""
        p = next(self.parameters())
        image = frame.image.to(p.device, p.dtype)
        K, T = frame.K.to(p.device, p.dtype), frame.T_world_cam.to(p.device, p.dtype)
        depth = None if frame.depth is None else frame.depth.to(p.device, p.dtype)
        depth_m, F_d = self.depth_prior(image, depth)
        timer.lap("depth")
        geometry = None
        if self.cfg.image_encoder.geometric_channels:
            c = self.cfg.lifter
            geometry = geometric_image(depth_m, K, T, c.min_depth_m, c.max_depth_m, c.floor_z_m)
        feats = self.image_encoder(image, geometry)
        timer.lap("encoder")
        lifted = self.lifter(depth_m, F_d.to(p.dtype), K, T)
        timer.lap("lifter")
        return feats, lifted, depth_m

    def _context(self, frame: Frame, feats: list[Tensor], b: int) -> CameraContext:
        p = next(self.parameters())
        return CameraContext(frame.K[b].to(p.device, p.dtype), frame.T_world_cam[b].to(p.device, p.dtype), frame.image_hw, [f[b : b + 1] for f in feats])

    def _run_gse(self, gs: GaussianSet, ctx: CameraContext) -> dict[str, GaussianSet]:
        stages = {}
        for i, blk in enumerate(self.gse):
            gs = blk(gs, ctx)
            stages[f"gse{i + 1}"] = gs
        return stages

    def fuse(self, gs: GaussianSet) -> GaussianSet:
        """CAVF of ``gs`` with the configured confidence, voxel, temperature and origin."""
        f = self.cfg.fusion
        conf = primitive_confidence(gs.sem_logits, gs.opacities, f.p, f.h_max, f.confidence_transform)
        return voxel_fusion(gs, conf, f.voxel_size_m, f.temperature, f.origin_m)[0]

    def splat(self, gs: GaussianSet, grid: VoxelGrid) -> Tensor:
        """``[X, Y, Z, 12]`` probabilities of ``gs`` on ``grid``."""
        return splat_to_grid(gs, grid, self.cfg.splat.radius_sigma)

    # -- monocular ---------------------------------------------------------------------------
    def forward_mono(self, frame: Frame, grids: list[VoxelGrid] | VoxelGrid | None = None, splat_stages: Sequence[str] | None = None) -> MonoOutput:
        """Monocular prediction of every batch item (see module docstring).

        ``splat_stages`` limits ``stage_probs`` to those stages (e.g. the supervised ones during
        training; unknown names are ignored); None splats every stage."""
        self._check_frame(frame)
        B = frame.batch_size
        grid_list = _grid_list(grids, B)
        timer = _Timer()
        feats, lifted, depth_m = self._local(frame, timer)
        all_stages, all_probs = [], []
        for b in range(B):
            ctx = self._context(frame, feats, b)
            stages = self._run_gse(lifted[b], ctx)
            timer.lap("gse")
            final = stages[f"gse{len(self.gse)}"] if len(self.gse) else lifted[b]
            if self.dte is not None:
                final = self.dte(final, None, ctx)[0]
            timer.lap("dte")
            if self.cfg.uses_cavf:
                final = self.fuse(final)
            timer.lap("cavf")
            stages["dte"] = final
            all_stages.append(stages)
            if grid_list[b] is not None:
                all_probs.append({k: self.splat(v, grid_list[b]) for k, v in stages.items() if splat_stages is None or k in splat_stages})
                timer.lap("splat")
        return MonoOutput(all_stages, all_probs if grids is not None else None, depth_m, timer.done())

    def forward(self, frame: Frame, grids: list[VoxelGrid] | VoxelGrid | None = None) -> MonoOutput:
        """Same as :meth:`forward_mono` (so DDP / hooks see the monocular path)."""
        return self.forward_mono(frame, grids)

    # -- embodied ----------------------------------------------------------------------------
    def new_memory(self, device: torch.device | str | None = None):
        """An empty ``GaussianMemory`` matching this model: one primitive per CAVF voxel, or an
        accumulating one (``fuse=False``) for the variants that keep every primitive."""
        p = next(self.parameters())
        device = p.device if device is None else device
        from tgsformer_core.mapping.memory import GaussianMemory

        f = self.cfg.fusion
        fuse = self.cfg.variant not in ("tgsformer_c", "no_cavf")
        return GaussianMemory(f.voxel_size_m, f.temperature, f.p, f.h_max, self.cfg.embed_dim, self.cfg.memory.cell_size_m, device, p.dtype, fuse=fuse)

    def _observed_pixels(self, frame: Frame) -> Tensor | None:
        """``[H, W] bool`` pixels of a sensor-depth frame with a usable return (None: every pixel).

        The memory retrieves (and so may rewrite) only history seen through these pixels: a
        pixel without a return (0 / NaN / inf / out of range) is not evidence of free space, so
        frames with holes or no valid depth at all leave what is stored behind the holes intact.
        A predicted depth prior (``depth_anything``) observes every pixel.
        """
        if frame.depth is None or self.cfg.depth_prior.source != "sensor":
            return None
        c = self.cfg.lifter
        return valid_depth_pixels(frame.depth[0, 0], c.min_depth_m, c.max_depth_m)

    def step(
        self, frame: Frame, memory, grid: VoxelGrid | None = None, all_stage_probs: bool | None = None, splat_stages: Sequence[str] | None = None
    ) -> StepOutput:
        """One embodied step on a batch of one frame; mutates ``memory``.

        Args:
            frame: ``B = 1`` posed frame.
            memory: from :meth:`new_memory` (a ``GaussianMemory``; accumulating, ``fuse=False``,
                for 'tgsformer_c' / 'no_cavf').
            grid: splat the final set (and stages) here; None skips splatting.
            all_stage_probs: splat every stage into ``stage_probs`` (for the multi-stage loss) or
                only 'dte'; None = every stage in training mode, only 'dte' in eval mode.
            splat_stages: when splatting every stage, only these ('dte' is always splatted).
        """
        self._check_frame(frame)
        if frame.batch_size != 1:
            raise InputError(f"frame: expected a batch of 1 for step(), got {frame.batch_size}")
        variant = self.cfg.variant
        if variant in ("tgsformer_c", "no_cavf") and getattr(memory, "fuse", True):
            raise InputError(
                f"memory: variant {variant!r} keeps every primitive; expected an accumulating GaussianMemory(fuse=False) (model.new_memory()), got one that fuses"
            )
        timer = _Timer()
        feats, lifted, _ = self._local(frame, timer)
        ctx = self._context(frame, feats, 0)
        stages = self._run_gse(lifted[0], ctx)
        local = stages[f"gse{len(self.gse)}"] if len(self.gse) else lifted[0]
        timer.lap("gse")
        m = self.cfg.memory
        retrieved, handles = memory.query_fov(ctx.K, ctx.T_world_cam, frame.image_hw, m.near_m, m.far_m, pixel_valid=self._observed_pixels(frame))
        retrieved = retrieved.to(local.device, local.dtype)
        timer.lap("memory_query")
        deferred = value_checks_are_deferred()  # then validate what is written to the memory here
        if variant == "tgsformer_c":  # concatenation baseline: no DTE, no CAVF
            final = GaussianSet.cat([local, retrieved])
            timer.lap("dte")
            memory.insert((local.validate() if deferred else local).detach())
        else:
            if self.dte is None:
                loc, hist = local, retrieved
            elif variant == "no_temporal":
                loc, hist = self.dte(local, None, ctx)[0], retrieved
            else:
                loc, hist = self.dte(local, retrieved, ctx)
            timer.lap("dte")
            union = loc if hist is None or len(hist) == 0 else GaussianSet.cat([loc, hist])
            final = self.fuse(union) if self.cfg.uses_cavf else union
            timer.lap("cavf")
            memory.update(handles, (final.validate() if deferred else final).detach())
        timer.lap("memory_update")
        stages["dte"] = final
        probs, stage_probs = None, {}
        if grid is not None:
            every = self.training if all_stage_probs is None else all_stage_probs
            for k in stages if every else ["dte"]:
                if splat_stages is not None and k != "dte" and k not in splat_stages:
                    continue
                stage_probs[k] = self.splat(stages[k], grid)
            probs = stage_probs["dte"]
            timer.lap("splat")
        return StepOutput(stages, final, probs, stage_probs, len(lifted[0]), len(retrieved), len(final), len(memory), timer.done())

    # -- training helpers --------------------------------------------------------------------
    def set_stage(self, stage: int) -> TGSFormer:
        """Stage 1: everything trainable but the frozen depth prior. Stage 2: only the DTE
        (``requires_grad`` off and eval mode, i.e. frozen BatchNorm / dropout, for the rest)."""
        if stage not in (1, 2):
            raise InputError(f"stage: expected 1 or 2, got {stage!r}")
        if stage == 2 and self.dte is None:
            raise InputError(f"stage: 2 trains only the DTE, but this model has none (variant={self.cfg.variant!r}, temporal.mode={self.cfg.temporal.mode!r})")
        self._stage = stage
        for name, p in self.named_parameters():
            p.requires_grad_(name.startswith("dte.") if stage == 2 else True)
        if not self.depth_prior.trainable:
            self.depth_prior.requires_grad_(False)
        return self.train(self.training)

    def frozen_for_stage2(self) -> TGSFormer:
        """Shorthand for ``set_stage(2)`` (returns self)."""
        return self.set_stage(2)

    @property
    def stage(self) -> int:
        return self._stage

    def train(self, mode: bool = True) -> TGSFormer:
        super().train(mode)
        if getattr(self, "_stage", 1) == 2:
            for name, child in self.named_children():
                if name != "dte":
                    child.eval()
        return self

    def param_groups(
        self, base_lr: float, weight_decay: float, backbone_lr_mult: float | None = None, dte_lr_mult: float = 1.0, geometry_lr_mult: float = 1.0
    ) -> list[dict]:
        """AdamW parameter groups of the trainable parameters.

        Groups 'backbone' (lr ``base_lr * backbone_lr_mult``, default ``cfg.image_encoder.lr_mult``),
        'geometry' (the backbone's geometry stem, ``image_encoder.geometric_channels``: ``base_lr *
        backbone_lr_mult * geometry_lr_mult``, so a stem that starts at zero can catch up with the
        trained RGB one), 'dte' (``base_lr * dte_lr_mult``; the paper's stage 2 uses
        ``cfg.temporal.stage2_lr_mult``) and 'rest' (``base_lr``), each split into a decayed part
        and a ``*_no_decay`` part (biases and norm weights: every parameter with ``ndim <= 1``).
        Empty groups are left out.
        """
        mult = self.cfg.image_encoder.lr_mult if backbone_lr_mult is None else backbone_lr_mult
        lrs = {"backbone": base_lr * mult, "geometry": base_lr * mult * geometry_lr_mult, "dte": base_lr * dte_lr_mult, "rest": base_lr}
        buckets: dict[str, list] = {}
        for name, p in self.named_parameters():
            if not p.requires_grad:
                continue
            if name.startswith(GEOMETRY_STEM_PREFIX):
                part = "geometry"
            elif name.startswith("image_encoder.backbone."):
                part = "backbone"
            else:
                part = "dte" if name.startswith("dte.") else "rest"
            key = part + ("_no_decay" if p.ndim <= 1 else "")
            buckets.setdefault(key, []).append(p)
        groups = []
        for part in ("backbone", "geometry", "dte", "rest"):
            for suffix, wd in (("", weight_decay), ("_no_decay", 0.0)):
                if part + suffix in buckets:
                    groups.append({"name": part + suffix, "params": buckets[part + suffix], "lr": lrs[part], "weight_decay": wd})
        return groups

    def parameter_counts(self) -> dict[str, int]:
        """Parameters per top-level component (and 'total', 'trainable')."""
        out = {name: sum(p.numel() for p in child.parameters()) for name, child in self.named_children()}
        out["total"] = sum(p.numel() for p in self.parameters())
        out["trainable"] = sum(p.numel() for p in self.parameters() if p.requires_grad)
        return out
