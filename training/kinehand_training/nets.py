"""The networks (paper Sec. IV-D, Fig. 4; DESIGN.md §4).

- `BasicCNN`: the small DeepPrior-style network of Box-, Rot-, ScaleNet and the CNN ParamNet:
  three convolutions with max pooling, two fully connected layers, a linear output; ReLU
  units, weights U(-2/√m, 2/√m) with m the layer's fan-in (the paper's initialization),
  biases 0. The sizes are set for this project's CPU budget (DESIGN.md §6: the whole cascade at
  800+ frames/s on two cores): C8 5×5, P2, C8 3×3, P2, C8 3×3, P2, FC 512, FC 512, OUT.
- `PatchCNN`: the same kind of network (convolutions with ReLU, two fully connected layers,
  a linear output, the paper's initialization) laid out for this CPU's latency: the input is
  cut into p×p patches (`pixel_unshuffle`, p² channels), then 3×3 convolutions that
  downsample by their stride instead of by max pooling. A small convolution costs libtorch
  about the same fixed time whatever its size, and a one-channel input is its slowest case, so
  fewer, wider layers on the patches run several times faster at batch 1 (docs/PERFORMANCE.md).
- `ResNetParamNet`: ResNet-50-style bottleneck modules adapted to the small depth input,
  He-normal initialization.
"""

import math

import torch
from torch import Tensor, nn


def paper_uniform_(module: nn.Module) -> None:
    """Weights U(-2/√m, 2/√m) (m: fan-in), biases 0, for every conv and linear layer."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d | nn.Linear):
            fan_in = m.weight[0].numel()
            bound = 2.0 / math.sqrt(fan_in)
            nn.init.uniform_(m.weight, -bound, bound)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


class MaxPool2(nn.Module):
    """2×2 max pooling, stride 2, odd sizes rounded down (as nn.MaxPool2d(2)), as two
    element-wise maxima of strided views: on CPU several times faster than max_pool2d, which
    computes indices even without gradients, and than a reshaped amax."""

    def forward(self, x: Tensor) -> Tensor:
        h2, w2 = x.size(2) // 2, x.size(3) // 2
        cols = torch.maximum(x[:, :, : 2 * h2, 0 : 2 * w2 : 2], x[:, :, : 2 * h2, 1 : 2 * w2 : 2])
        return torch.maximum(cols[:, :, 0::2], cols[:, :, 1::2])


class BasicCNN(nn.Module):
    """(B, 1, n, n) -> (B, outputs)."""

    patch: torch.jit.Final[int]

    def __init__(
        self,
        size: int,
        outputs: int,
        channels: tuple[int, int, int] = (8, 8, 8),
        fc: int = 512,
    ):
        super().__init__()
        if size < 8:
            raise ValueError(f"input size {size} must be at least 8")
        c1, c2, c3 = channels
        side = size // 2 // 2 // 2  # three 2×2 poolings, rounding down
        # Pooling before the ReLU: the same function (max and ReLU commute), ReLU on a
        # quarter of the values. The layer indices (0, 3, 6) are those of conv-ReLU-pool, so
        # checkpoints of either order load.
        self.features = nn.Sequential(
            nn.Conv2d(1, c1, 5, padding=2),
            MaxPool2(),
            nn.ReLU(),
            nn.Conv2d(c1, c2, 3, padding=1),
            MaxPool2(),
            nn.ReLU(),
            nn.Conv2d(c2, c3, 3, padding=1),
            MaxPool2(),
            nn.ReLU(),
            nn.Flatten(),
        )
        self.head = nn.Sequential(
            nn.Linear(c3 * side * side, fc),
            nn.ReLU(),
            nn.Linear(fc, fc),
            nn.ReLU(),
            nn.Linear(fc, outputs),
        )
        paper_uniform_(self)
        self.patch = 1

    def forward(self, x: Tensor) -> Tensor:
        return self.head(self.features(x))

    def forward_patches(self, x: Tensor) -> Tensor:
        """`forward` (patches of one pixel: the image itself)."""
        return self.forward(x)


class PatchSpec:
    """A `PatchCNN` layout, written `P|L,L,...|F` (e.g. `1|8k3/2,16/2,32/2|256`): patch side P,
    then one layer per entry — `C[kK][/S]` a K×K convolution (default 3) with C output
    channels and stride S (default 1), or `p` a 2×2 max pooling of the layer before (taken
    before its ReLU, the same function) — and two fully connected layers of F units."""

    def __init__(self, text: str):
        try:
            patch, layers, fc = text.split("|")
            self.patch = int(patch)
            self.layers: list[tuple[str, int, int, int]] = []
            for part in layers.split(","):
                if part == "p":
                    self.layers.append(("pool", 0, 0, 0))
                    continue
                spec, _, stride = part.partition("/")
                ch, _, k = spec.partition("k")
                self.layers.append(("conv", int(ch), int(k or 3), int(stride or 1)))
            self.fc = int(fc)
        except ValueError as e:
            raise ValueError(f"bad patch-CNN layout {text!r} (want e.g. 1|8k3/2,16/2|256)") from e
        if self.patch < 1 or self.fc < 1 or not self.layers or self.layers[0][0] != "conv":
            raise ValueError(f"bad patch-CNN layout {text!r}")
        for kind, ch, k, st in self.layers:
            if kind == "conv" and (ch < 1 or k not in (1, 3, 5) or st not in (1, 2)):
                raise ValueError(
                    f"bad patch-CNN layout {text!r}: channels >= 1, kernel 1, 3 or 5, stride 1 or 2"
                )
        self.text = text

    def __repr__(self) -> str:
        return self.text


class PatchCNN(nn.Module):
    """(B, 1, n, n) -> (B, outputs): p×p patches as p² channels, convolutions (ReLU; down-
    sampling by stride or max pooling), FC, FC, linear out; the paper's uniform
    initialization.

    `forward_patches` takes the input already cut into patches, (B, p², n/p, n/p) in
    `pixel_unshuffle`'s channel order (row offset × p + column offset): the Rust estimator
    writes its windows in that layout."""

    patch: torch.jit.Final[int]

    def __init__(self, size: int, outputs: int, spec: PatchSpec):
        super().__init__()
        if size % spec.patch:
            raise ValueError(f"input size {size} is not a multiple of the patch {spec.patch}")
        self.patch = spec.patch
        c, side = spec.patch * spec.patch, size // spec.patch
        layers: list[nn.Module] = []
        for kind, ch, k, stride in spec.layers:
            if kind == "pool":
                # pooling before the previous layer's ReLU: the same function, ReLU on less
                relu = layers.pop()
                layers += [MaxPool2(), relu]
                side //= 2
                continue
            layers += [nn.Conv2d(c, ch, k, stride=stride, padding=k // 2), nn.ReLU()]
            c, side = ch, (side - 1) // stride + 1
        layers.append(nn.Flatten())
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(
            nn.Linear(c * side * side, spec.fc),
            nn.ReLU(),
            nn.Linear(spec.fc, spec.fc),
            nn.ReLU(),
            nn.Linear(spec.fc, outputs),
        )
        paper_uniform_(self)

    def forward(self, x: Tensor) -> Tensor:
        if self.patch > 1:
            x = nn.functional.pixel_unshuffle(x, self.patch)
        return self.forward_patches(x)

    def forward_patches(self, x: Tensor) -> Tensor:
        return self.head(self.features(x))


class Bottleneck(nn.Module):
    """1×1 reduce, k×k, 1×1 expand (×4), identity or projected shortcut."""

    def __init__(self, cin: int, width: int, stride: int, kernel: int = 3):
        super().__init__()
        cout = 4 * width
        self.body = nn.Sequential(
            nn.Conv2d(cin, width, 1, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(),
            nn.Conv2d(width, width, kernel, stride=stride, padding=kernel // 2, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(),
            nn.Conv2d(width, cout, 1, bias=False),
            nn.BatchNorm2d(cout),
        )
        if stride != 1 or cin != cout:
            self.shortcut: nn.Module = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.BatchNorm2d(cout)
            )
        else:
            self.shortcut = nn.Identity()
        self.relu = nn.ReLU()

    def forward(self, x: Tensor) -> Tensor:
        return self.relu(self.body(x) + self.shortcut(x))


class ResNetParamNet(nn.Module):
    """ResNet-50-style ParamNet for the (B, 1, n, n) window: a 5×5 stem, residual modules of
    bottleneck blocks (blocks, width) = (2, 16), (2, 32) /2, (2, 64) /2, global average
    pooling, FC 512, linear output. He-normal weights (fan-out, ReLU gain)."""

    patch: torch.jit.Final[int]

    def __init__(self, size: int, outputs: int, stages=((2, 16), (2, 32), (2, 64)), fc=512):
        super().__init__()
        del size  # global pooling: any size
        layers: list[nn.Module] = [
            nn.Conv2d(1, 32, 5, padding=2, bias=False),
            nn.BatchNorm2d(32),
            nn.ReLU(),
            nn.MaxPool2d(2),
        ]
        cin = 32
        for i, (blocks, width) in enumerate(stages):
            for b in range(blocks):
                layers.append(Bottleneck(cin, width, stride=2 if (i > 0 and b == 0) else 1))
                cin = 4 * width
        layers += [nn.AdaptiveAvgPool2d(1), nn.Flatten()]
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(cin, fc), nn.ReLU(), nn.Linear(fc, outputs))
        self.patch = 1
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.Linear):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.zeros_(m.bias)

    def forward(self, x: Tensor) -> Tensor:
        return self.head(self.features(x))

    def forward_patches(self, x: Tensor) -> Tensor:
        """`forward` (patches of one pixel: the image itself)."""
        return self.forward(x)
