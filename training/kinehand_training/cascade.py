"""The whole cascade as one module (paper Fig. 3, DESIGN.md §4): BoxNet -> re-crop -> RotNet ->
rotate -> ScaleNet -> rescale -> ParamNet, returning Λ (or joints) and t, α_z, s.

`Cascade.forward(x)` takes pre-processed images (B, 176, 176) or (B, 1, 176, 176) and returns
`(out, t, alpha, s)`:

- `out`: Λ (B, 61) in the normalized frame for the Variable and Fixed Hand variants (the
  Fixed Hand fills Λ[6..36] with its fixed shape), or 21 joints (B, 63) in the normalized
  frame for the Direct variant;
- `t` (B, 3) mm, `alpha` (B,) rad, `s` (B,): the cascade's estimates (0, 0, 1 for a stage
  that is not part of the variant).

The joints in the cube frame are `from_normalized(FKINE(Λ), t, alpha, s)`: the Rust side
(estimator/) runs FKINE and the back-transform itself; training runs the Python twin.

The exported module also has one entry per stage (`box_stage`, `rot_stage`, `scale_stage`,
`param_stage`): each runs one network on its input already cut into the network's patches
(see `nets.PatchCNN`). The Rust estimator pools the input, samples every window itself
(`geometry.normalize_window`'s arithmetic, in one pass per window) and calls these, so the
graph holds only the networks: the warps' hundreds of small tensor operations cost more than
the networks at batch 1.
"""

import torch
from torch import Tensor, nn

from . import geometry as g
from .fkine import FKine
from .nets import BasicCNN, PatchCNN, PatchSpec, ResNetParamNet

KINDS = ("direct", "fixed", "variable")
NETS = ("cnn", "pcnn", "resnet")
AUX_NETS = ("cnn", "pcnn")
# The default model's layouts (nets.PatchSpec), chosen by measured accuracy and latency
# (docs/TRAINING.md "The latency-first networks"): stride-2 3×3 convolutions from the full
# window resolution, FC 512 for the ParamNet (a 256-unit head lost 2 mm), FC 128 for the rest.
PARAM_PCNN = "1|8k3/2,16/2,32/2|512"
AUX_PCNN = "1|8k3/2,16/2|128"
STAGES = ("box", "rot", "scale")
OUTPUTS = {"direct": 63, "fixed": 31, "variable": 61}

# The ParamNet's linear outputs are scaled to Λ's units around a neutral hand (see
# `Cascade.__init__`): base translation 20 mm, base rotation 1 rad, base vectors 10 mm,
# bones 5 mm, angles 0.5 rad per unit; Direct joints 40 mm per unit.
LAMBDA_UNIT = [20.0] * 3 + [1.0] * 3 + [10.0] * 15 + [5.0] * 15 + [0.5] * 25
DIRECT_UNIT_MM = 40.0
BOX_UNIT_MM = 30.0
SCALE_UNIT = 0.1


class Cascade(nn.Module):
    use_box: torch.jit.Final[bool]
    use_rot: torch.jit.Final[bool]
    use_scale: torch.jit.Final[bool]
    kind: torch.jit.Final[int]
    crop_px: torch.jit.Final[int]
    aux_px: torch.jit.Final[int]
    half_mm: torch.jit.Final[float]
    window_mm: torch.jit.Final[float]
    box_unit_mm: torch.jit.Final[float]
    scale_unit: torch.jit.Final[float]
    direct_unit_mm: torch.jit.Final[float]

    def __init__(
        self,
        kind: str = "variable",
        net: str = "cnn",
        stages: tuple[str, ...] = STAGES,
        mean_shape: Tensor | None = None,
        crop_px: int = 64,
        aux_px: int = 32,
        aux_net: str = "cnn",
        param_pcnn: str = PARAM_PCNN,
        aux_pcnn: str = AUX_PCNN,
    ):
        """`mean_shape`: Λ[6..36] of the training set in the normalized frame (the neutral
        hand of the output scaling, and the Fixed Hand's shape). `net` is the ParamNet,
        `aux_net` the Box/Rot/ScaleNet kind; the patch CNNs' layouts are `param_pcnn` and
        `aux_pcnn`."""
        super().__init__()
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, not {kind!r}")
        if net not in NETS:
            raise ValueError(f"net must be one of {NETS}, not {net!r}")
        if aux_net not in AUX_NETS:
            raise ValueError(f"aux_net must be one of {AUX_NETS}, not {aux_net!r}")
        for s in stages:
            if s not in STAGES:
                raise ValueError(f"stage must be one of {STAGES}, not {s!r}")
        if (crop_px, aux_px) != (64, 32):
            # the two sources below are the input pooled by 2 and by 4
            raise ValueError(
                "this cascade samples 64-pixel ParamNet and 32-pixel Rot/Scale windows"
            )
        self.kind = KINDS.index(kind)
        self.kind_name = kind
        self.net_name = net
        self.stage_names = [s for s in STAGES if s in stages]
        self.use_box = "box" in stages
        self.use_rot = "rot" in stages
        self.use_scale = "scale" in stages
        self.crop_px = crop_px
        self.aux_px = aux_px
        self.half_mm = g.HALF_MM
        self.window_mm = g.WINDOW_MM
        self.box_unit_mm = BOX_UNIT_MM
        self.scale_unit = SCALE_UNIT
        self.direct_unit_mm = DIRECT_UNIT_MM
        self.aux_net_name = aux_net
        self.param_pcnn = param_pcnn if net == "pcnn" else ""
        self.aux_pcnn = aux_pcnn if aux_net == "pcnn" else ""

        def aux(size: int, outputs: int) -> nn.Module:
            if aux_net == "pcnn":
                return PatchCNN(size, outputs, PatchSpec(aux_pcnn))
            return BasicCNN(size, outputs)

        self.box = aux(g.INPUT_PX // 4, 3)
        self.rot = aux(aux_px, 1)
        self.scale = aux(aux_px, 1)
        outputs = OUTPUTS[kind]
        if net == "cnn":
            self.param: nn.Module = BasicCNN(crop_px, outputs)
        elif net == "pcnn":
            self.param = PatchCNN(crop_px, outputs, PatchSpec(param_pcnn))
        else:
            self.param = ResNetParamNet(crop_px, outputs)
        if mean_shape is None:
            from .fkine import typical_adult_shape

            mean_shape = torch.tensor(typical_adult_shape())
        assert mean_shape.shape == (30,), "mean shape is Λ[6..36]"
        offset = torch.zeros(61)
        offset[6:36] = mean_shape.float()
        self.register_buffer("lam_offset", offset)
        self.register_buffer("lam_unit", torch.tensor(LAMBDA_UNIT))

    # -- the stages ---------------------------------------------------------------------

    def sources(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """The input pooled by 2 (88 px, the ParamNet window's resolution) and by 4 (44 px:
        BoxNet's input and the Rot/ScaleNet windows' resolution), over measured pixels."""
        half = g.pool_depth(x, 2)
        return half, g.pool_depth(half, 2)

    def box_estimate(self, quarter: Tensor) -> Tensor:
        return self.box_unit_mm * self.box(quarter)

    def rot_estimate(self, window: Tensor) -> Tensor:
        return self.rot(window).squeeze(1)

    def scale_estimate(self, window: Tensor) -> Tensor:
        return 1.0 + self.scale_unit * self.scale(window).squeeze(1)

    def window(self, src: Tensor, t: Tensor, alpha: Tensor, s: Tensor, px: int) -> Tensor:
        return g.normalize_window(src, t, alpha, s, px, self.half_mm, self.window_mm)

    def estimates(self, quarter: Tensor, upto: int = 3) -> tuple[Tensor, Tensor, Tensor]:
        """t, α, s of the enabled stages before stage `upto`, from the input pooled by 4."""
        B = quarter.size(0)
        t = torch.zeros(B, 3, dtype=quarter.dtype, device=quarter.device)
        alpha = torch.zeros(B, dtype=quarter.dtype, device=quarter.device)
        s = torch.ones(B, dtype=quarter.dtype, device=quarter.device)
        if self.use_box and upto > 0:
            t = self.box_estimate(quarter)
        if self.use_rot and upto > 1:
            alpha = self.rot_estimate(self.window(quarter, t, alpha, s, self.aux_px))
        if self.use_scale and upto > 2:
            s = self.scale_estimate(self.window(quarter, t, alpha, s, self.aux_px))
        return t, alpha, s

    def params_of(self, raw: Tensor) -> Tensor:
        """The ParamNet's raw outputs -> Λ (B, 61) or joints (B, 63)."""
        if self.kind == 0:
            return self.direct_unit_mm * raw
        if self.kind == 1:
            B = raw.size(0)
            lam = self.lam_offset.unsqueeze(0).repeat(B, 1)
            unit = self.lam_unit
            lam[:, 0:6] = lam[:, 0:6] + unit[0:6] * raw[:, 0:6]
            lam[:, 36:61] = lam[:, 36:61] + unit[36:61] * raw[:, 6:31]
            return lam
        return self.lam_offset + self.lam_unit * raw

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        if x.dim() == 3:
            x = x.unsqueeze(1)
        half, quarter = self.sources(x)
        return self.forward_pooled(half, quarter)

    @torch.jit.export
    def forward_pooled(self, half: Tensor, fourth: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """`forward` from the input already pooled by 2 (B, 1, 88, 88) and by 4 (B, 1, 44, 44)
        as `sources` pools it: the Rust estimator pools in its own loop (a fused pass over
        each frame costs far less than the graph's whole-batch element-wise ops)."""
        t, alpha, s = self.estimates(fourth)
        out = self.params_of(self.param(self.window(half, t, alpha, s, self.crop_px)))
        return out, t, alpha, s

    # -- one entry per stage, for the Rust estimator's own windows ----------------------

    def patches(self) -> dict[str, int]:
        """The patch side each stage's entry expects its input cut into."""
        return {n: int(getattr(self, n).patch) for n in ("box", "rot", "scale", "param")}

    @torch.jit.export
    def box_stage(self, quarter: Tensor) -> Tensor:
        """t (B, 3) mm from the input pooled by 4, cut into BoxNet's patches."""
        return self.box_unit_mm * self.box.forward_patches(quarter)

    @torch.jit.export
    def rot_stage(self, window: Tensor) -> Tensor:
        """α_z (B,) rad from the `aux_px` window at (t, 0, 1), in RotNet's patches."""
        return self.rot.forward_patches(window).squeeze(1)

    @torch.jit.export
    def scale_stage(self, window: Tensor) -> Tensor:
        """s (B,) from the `aux_px` window at (t, α_z, 1), in ScaleNet's patches."""
        return 1.0 + self.scale_unit * self.scale.forward_patches(window).squeeze(1)

    @torch.jit.export
    def param_stage(self, window: Tensor) -> Tensor:
        """Λ (B, 61) or joints (B, 63) from the `crop_px` window at (t, α_z, s), in the
        ParamNet's patches."""
        return self.params_of(self.param.forward_patches(window))


class Joints(nn.Module):
    """Normalized-frame outputs of a cascade -> joints (B, 21, 3) in the normalized frame
    (FKINE for Λ, a reshape for Direct)."""

    def __init__(self, kind: str):
        super().__init__()
        self.direct = kind == "direct"
        self.fkine = FKine()

    def forward(self, out: Tensor) -> Tensor:
        if self.direct:
            return out.view(out.size(0), 21, 3)
        return self.fkine(out)
