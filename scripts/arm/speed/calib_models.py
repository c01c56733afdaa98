"""The calibration architectures of the ARM speed model, rebuilt in PyTorch from their papers and the published
layer lists (no code taken from their repositories), in the variants the published board timings used:

- ncnn's benchmark set (Tencent/ncnn benchmark/README.md, benchncnn): the layer counts of each benchmark/*.param
  were checked against these builds (squeezenet is v1.1 at 227x227, mobilenet_v3 the Large one, mobilenet_v2 the
  Caffe port with an expansion convolution in its first block, googlenet and alexnet the BVLC Caffe models with
  LRN, alexnet with its grouped convolutions);
- YOLO11n and YOLO11s at 640x640 (the Ultralytics Raspberry Pi guide), from the yolo11.yaml layer table and the
  Ultralytics modules' published structure (C3k2, SPPF, C2PSA, the decoupled Detect head with DFL decoding).

Weights are random: they do not change the instructions a dense kernel executes. `MODELS` maps a name to
(builder, input shape, parameter count published for the architecture or None); `build(name)` returns the
module in eval mode with every BatchNorm holding non-trivial statistics.
"""

from __future__ import annotations

import math
from typing import Callable, Dict, List, Optional, Tuple

import torch
from torch import nn
from torch.nn import functional as F


def cbr(cin, cout, k=3, s=1, p=None, g=1, act: Optional[nn.Module] = None, bias=False) -> nn.Sequential:
    """Conv + BatchNorm (+ activation; ReLU when act is None, nothing when act is False)."""
    p = k // 2 if p is None else p
    layers = [nn.Conv2d(cin, cout, k, s, p, groups=g, bias=bias), nn.BatchNorm2d(cout)]
    if act is None:
        layers.append(nn.ReLU(inplace=True))
    elif act is not False:
        layers.append(act)
    return nn.Sequential(*layers)


def make_divisible(v, divisor=8, min_value=None) -> int:
    min_value = min_value or divisor
    new = max(min_value, int(v + divisor / 2) // divisor * divisor)
    return new + divisor if new < 0.9 * v else new


class Classifier(nn.Module):
    """features -> global average pool -> [dropout] -> linear -> softmax (the benchmark graphs end in Softmax)."""

    def __init__(self, features: nn.Module, channels: int, classes=1000, hidden: Optional[nn.Module] = None):
        super().__init__()
        self.features, self.hidden = features, hidden
        self.fc = nn.Linear(channels, classes)

    def forward(self, x):
        x = F.adaptive_avg_pool2d(self.features(x), 1).flatten(1)
        if self.hidden is not None:
            x = self.hidden(x)
        return F.softmax(self.fc(x), dim=1)


# ---- SqueezeNet v1.1 -------------------------------------------------------------------------------------------
class Fire(nn.Module):
    def __init__(self, cin, squeeze, e1, e3):
        super().__init__()
        self.squeeze = nn.Sequential(nn.Conv2d(cin, squeeze, 1), nn.ReLU(inplace=True))
        self.e1 = nn.Sequential(nn.Conv2d(squeeze, e1, 1), nn.ReLU(inplace=True))
        self.e3 = nn.Sequential(nn.Conv2d(squeeze, e3, 3, padding=1), nn.ReLU(inplace=True))

    def forward(self, x):
        x = self.squeeze(x)
        return torch.cat([self.e1(x), self.e3(x)], 1)


class SqueezeNet11(nn.Module):
    def __init__(self):
        super().__init__()
        pool = lambda: nn.MaxPool2d(3, 2, ceil_mode=True)  # noqa: E731  (Caffe pooling rounds up)
        self.features = nn.Sequential(
            nn.Conv2d(3, 64, 3, 2), nn.ReLU(inplace=True), pool(),
            Fire(64, 16, 64, 64), Fire(128, 16, 64, 64), pool(),
            Fire(128, 32, 128, 128), Fire(256, 32, 128, 128), pool(),
            Fire(256, 48, 192, 192), Fire(384, 48, 192, 192), Fire(384, 64, 256, 256), Fire(512, 64, 256, 256),
            nn.Conv2d(512, 1000, 1), nn.ReLU(inplace=True),
        )  # fmt: skip

    def forward(self, x):
        return F.softmax(F.adaptive_avg_pool2d(self.features(x), 1).flatten(1), dim=1)


# ---- MobileNet v1, v2, v3-Large ---------------------------------------------------------------------------------
def mobilenet_v1() -> nn.Module:
    cfg = [(64, 1), (128, 2), (128, 1), (256, 2), (256, 1), (512, 2)] + [(512, 1)] * 5 + [(1024, 2), (1024, 1)]
    layers: List[nn.Module] = [cbr(3, 32, 3, 2)]
    cin = 32
    for cout, s in cfg:
        layers += [cbr(cin, cin, 3, s, g=cin), cbr(cin, cout, 1)]
        cin = cout
    return Classifier(nn.Sequential(*layers), 1024)


class InvertedResidual(nn.Module):
    """MobileNetV2 / MnasNet / MobileNetV3 / EfficientNet block: [expand 1x1] -> depthwise -> [SE] -> project."""

    def __init__(self, cin, cout, k, s, expand_ch, act: Callable[[], nn.Module], se: Optional[nn.Module] = None,
                 force_expand=False):  # fmt: skip
        super().__init__()
        layers: List[nn.Module] = []
        if expand_ch != cin or force_expand:
            layers.append(cbr(cin, expand_ch, 1, act=act()))
        layers.append(cbr(expand_ch, expand_ch, k, s, g=expand_ch, act=act()))
        if se is not None:
            layers.append(se)
        layers.append(cbr(expand_ch, cout, 1, act=False))
        self.block = nn.Sequential(*layers)
        self.residual = s == 1 and cin == cout

    def forward(self, x):
        y = self.block(x)
        return x + y if self.residual else y


def mobilenet_v2() -> nn.Module:
    cfg = [(1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1), (6, 160, 3, 2), (6, 320, 1, 1)]
    relu6 = lambda: nn.ReLU6(inplace=True)  # noqa: E731
    layers: List[nn.Module] = [cbr(3, 32, 3, 2, act=relu6())]
    cin = 32
    for t, c, n, s in cfg:
        for i in range(n):
            # the Caffe port of ncnn's benchmark keeps a 1x1 expansion in the first block (t=1)
            layers.append(InvertedResidual(cin, c, 3, s if i == 0 else 1, cin * t, relu6, force_expand=True))
            cin = c
    layers.append(cbr(cin, 1280, 1, act=relu6()))
    return Classifier(nn.Sequential(*layers), 1280)


class SqueezeExcite(nn.Module):
    def __init__(self, ch, squeeze, act: nn.Module, gate: nn.Module):
        super().__init__()
        self.fc1, self.fc2, self.act, self.gate = nn.Conv2d(ch, squeeze, 1), nn.Conv2d(squeeze, ch, 1), act, gate

    def forward(self, x):
        s = F.adaptive_avg_pool2d(x, 1)
        return x * self.gate(self.fc2(self.act(self.fc1(s))))


def mobilenet_v3_large() -> nn.Module:
    # kernel, expansion, out, SE, hard-swish, stride
    cfg = [
        (3, 16, 16, 0, 0, 1), (3, 64, 24, 0, 0, 2), (3, 72, 24, 0, 0, 1), (5, 72, 40, 1, 0, 2), (5, 120, 40, 1, 0, 1),
        (5, 120, 40, 1, 0, 1), (3, 240, 80, 0, 1, 2), (3, 200, 80, 0, 1, 1), (3, 184, 80, 0, 1, 1),
        (3, 184, 80, 0, 1, 1), (3, 480, 112, 1, 1, 1), (3, 672, 112, 1, 1, 1), (5, 672, 160, 1, 1, 2),
        (5, 960, 160, 1, 1, 1), (5, 960, 160, 1, 1, 1),
    ]  # fmt: skip
    layers: List[nn.Module] = [cbr(3, 16, 3, 2, act=nn.Hardswish())]
    cin = 16
    for k, e, c, se, hs, s in cfg:
        act = nn.Hardswish if hs else (lambda: nn.ReLU(inplace=True))
        block_se = SqueezeExcite(e, make_divisible(e // 4), nn.ReLU(inplace=True), nn.Hardsigmoid()) if se else None
        layers.append(InvertedResidual(cin, c, k, s, e, act, block_se))
        cin = c
    layers.append(cbr(cin, 960, 1, act=nn.Hardswish()))
    return Classifier(nn.Sequential(*layers), 1280, hidden=nn.Sequential(nn.Linear(960, 1280), nn.Hardswish()))


# ---- ShuffleNet v2 1.0x -----------------------------------------------------------------------------------------
class ShuffleUnit(nn.Module):
    def __init__(self, cin, cout, s):
        super().__init__()
        self.s = s
        branch = cout // 2
        if s == 2:
            self.left = nn.Sequential(cbr(cin, cin, 3, 2, g=cin, act=False), cbr(cin, branch, 1))
            right_in = cin
        else:
            right_in = branch
        self.right = nn.Sequential(
            cbr(right_in, branch, 1), cbr(branch, branch, 3, s, g=branch, act=False), cbr(branch, branch, 1)
        )

    def forward(self, x):
        if self.s == 1:
            a, b = x.chunk(2, dim=1)
            out = torch.cat([a, self.right(b)], 1)
        else:
            out = torch.cat([self.left(x), self.right(x)], 1)
        n, c, h, w = out.shape
        return out.view(n, 2, c // 2, h, w).transpose(1, 2).reshape(n, c, h, w)


def shufflenet_v2() -> nn.Module:
    layers: List[nn.Module] = [cbr(3, 24, 3, 2), nn.MaxPool2d(3, 2, 1)]
    cin = 24
    for cout, repeats in [(116, 4), (232, 8), (464, 4)]:
        for i in range(repeats):
            layers.append(ShuffleUnit(cin, cout, 2 if i == 0 else 1))
            cin = cout
    layers.append(cbr(cin, 1024, 1))
    return Classifier(nn.Sequential(*layers), 1024)


# ---- MnasNet-B1 1.0 ---------------------------------------------------------------------------------------------
def mnasnet() -> nn.Module:
    relu = lambda: nn.ReLU(inplace=True)  # noqa: E731
    layers: List[nn.Module] = [cbr(3, 32, 3, 2), cbr(32, 32, 3, 1, g=32), cbr(32, 16, 1, act=False)]
    cin = 16
    for c, k, s, e, n in [(24, 3, 2, 3, 3), (40, 5, 2, 3, 3), (80, 5, 2, 6, 3), (96, 3, 1, 6, 2), (192, 5, 2, 6, 4),
                          (320, 3, 1, 6, 1)]:  # fmt: skip
        for i in range(n):
            layers.append(InvertedResidual(cin, c, k, s if i == 0 else 1, cin * e, relu))
            cin = c
    layers.append(cbr(cin, 1280, 1))
    return Classifier(nn.Sequential(*layers), 1280)


# ---- EfficientNet-B0 --------------------------------------------------------------------------------------------
def efficientnet_b0() -> nn.Module:
    layers: List[nn.Module] = [cbr(3, 32, 3, 2, act=nn.SiLU())]
    cin = 32
    for e, k, s, c, n in [(1, 3, 1, 16, 1), (6, 3, 2, 24, 2), (6, 5, 2, 40, 2), (6, 3, 2, 80, 3), (6, 5, 1, 112, 3),
                          (6, 5, 2, 192, 4), (6, 3, 1, 320, 1)]:  # fmt: skip
        for i in range(n):
            se = SqueezeExcite(cin * e, max(1, cin // 4), nn.SiLU(), nn.Sigmoid())
            layers.append(InvertedResidual(cin, c, k, s if i == 0 else 1, cin * e, nn.SiLU, se))
            cin = c
    layers.append(cbr(cin, 1280, 1, act=nn.SiLU()))
    return Classifier(nn.Sequential(*layers), 1280)


# ---- RegNetY-400MF ----------------------------------------------------------------------------------------------
class RegNetYBlock(nn.Module):
    def __init__(self, cin, cout, s, group_width=8, se_ratio=0.25):
        super().__init__()
        self.body = nn.Sequential(
            cbr(cin, cout, 1),
            cbr(cout, cout, 3, s, g=cout // group_width),
            SqueezeExcite(cout, int(round(cin * se_ratio)), nn.ReLU(inplace=True), nn.Sigmoid()),
            cbr(cout, cout, 1, act=False),
        )
        self.proj = cbr(cin, cout, 1, s, act=False) if (s != 1 or cin != cout) else None

    def forward(self, x):
        skip = x if self.proj is None else self.proj(x)
        return F.relu(skip + self.body(x))


def regnety_400m() -> nn.Module:
    layers: List[nn.Module] = [cbr(3, 32, 3, 2)]
    cin = 32
    for width, depth in [(48, 1), (104, 3), (208, 6), (440, 6)]:
        for i in range(depth):
            layers.append(RegNetYBlock(cin, width, 2 if i == 0 else 1))
            cin = width
    return Classifier(nn.Sequential(*layers), 440)


# ---- ResNet-18, ResNet-50 ---------------------------------------------------------------------------------------
class Basic(nn.Module):
    expansion = 1

    def __init__(self, cin, planes, s):
        super().__init__()
        self.body = nn.Sequential(cbr(cin, planes, 3, s), cbr(planes, planes, 3, act=False))
        self.proj = cbr(cin, planes, 1, s, act=False) if (s != 1 or cin != planes) else None

    def forward(self, x):
        return F.relu(self.body(x) + (x if self.proj is None else self.proj(x)))


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin, planes, s):
        super().__init__()
        cout = planes * 4
        self.body = nn.Sequential(cbr(cin, planes, 1), cbr(planes, planes, 3, s), cbr(planes, cout, 1, act=False))
        self.proj = cbr(cin, cout, 1, s, act=False) if (s != 1 or cin != cout) else None

    def forward(self, x):
        return F.relu(self.body(x) + (x if self.proj is None else self.proj(x)))


def resnet(block, depths) -> nn.Module:
    layers: List[nn.Module] = [cbr(3, 64, 7, 2), nn.MaxPool2d(3, 2, 1)]
    cin = 64
    for i, (planes, n) in enumerate(zip([64, 128, 256, 512], depths)):
        for j in range(n):
            layers.append(block(cin, planes, 2 if (j == 0 and i > 0) else 1))
            cin = planes * block.expansion
    return Classifier(nn.Sequential(*layers), cin)


# ---- GoogLeNet (BVLC), AlexNet (BVLC) ---------------------------------------------------------------------------
class Inception(nn.Module):
    def __init__(self, cin, c1, c3r, c3, c5r, c5, cp):
        super().__init__()
        conv = lambda i, o, k: nn.Sequential(nn.Conv2d(i, o, k, padding=k // 2), nn.ReLU(inplace=True))  # noqa: E731
        self.b1 = conv(cin, c1, 1)
        self.b3 = nn.Sequential(conv(cin, c3r, 1), conv(c3r, c3, 3))
        self.b5 = nn.Sequential(conv(cin, c5r, 1), conv(c5r, c5, 5))
        self.bp = nn.Sequential(nn.MaxPool2d(3, 1, 1), conv(cin, cp, 1))

    def forward(self, x):
        return torch.cat([self.b1(x), self.b3(x), self.b5(x), self.bp(x)], 1)


def googlenet() -> nn.Module:
    pool = lambda: nn.MaxPool2d(3, 2, ceil_mode=True)  # noqa: E731
    lrn = lambda: nn.LocalResponseNorm(5, 1e-4, 0.75)  # noqa: E731
    features = nn.Sequential(
        nn.Conv2d(3, 64, 7, 2, 3), nn.ReLU(inplace=True), pool(), lrn(),
        nn.Conv2d(64, 64, 1), nn.ReLU(inplace=True), nn.Conv2d(64, 192, 3, padding=1), nn.ReLU(inplace=True), lrn(),
        pool(),
        Inception(192, 64, 96, 128, 16, 32, 32), Inception(256, 128, 128, 192, 32, 96, 64), pool(),
        Inception(480, 192, 96, 208, 16, 48, 64), Inception(512, 160, 112, 224, 24, 64, 64),
        Inception(512, 128, 128, 256, 24, 64, 64), Inception(512, 112, 144, 288, 32, 64, 64),
        Inception(528, 256, 160, 320, 32, 128, 128), pool(),
        Inception(832, 256, 160, 320, 32, 128, 128), Inception(832, 384, 192, 384, 48, 128, 128),
    )  # fmt: skip
    return Classifier(features, 1024)


class AlexNet(nn.Module):
    def __init__(self):
        super().__init__()
        relu = lambda: nn.ReLU(inplace=True)  # noqa: E731
        lrn = lambda: nn.LocalResponseNorm(5, 1e-4, 0.75)  # noqa: E731
        pool = lambda: nn.MaxPool2d(3, 2)  # noqa: E731
        self.features = nn.Sequential(
            nn.Conv2d(3, 96, 11, 4), relu(), lrn(), pool(),
            nn.Conv2d(96, 256, 5, padding=2, groups=2), relu(), lrn(), pool(),
            nn.Conv2d(256, 384, 3, padding=1), relu(),
            nn.Conv2d(384, 384, 3, padding=1, groups=2), relu(),
            nn.Conv2d(384, 256, 3, padding=1, groups=2), relu(), pool(),
        )  # fmt: skip
        self.classifier = nn.Sequential(
            nn.Linear(256 * 6 * 6, 4096), relu(), nn.Linear(4096, 4096), relu(), nn.Linear(4096, 1000)
        )

    def forward(self, x):
        return F.softmax(self.classifier(self.features(x).flatten(1)), dim=1)


# ---- ViT-B/32 at 384 (ncnn's vision_transformer), YOLOv4-tiny at 416 (ncnn's yolov4-tiny) ----------------------
class ViTBlock(nn.Module):
    def __init__(self, dim=768, heads=12, mlp=3072):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(dim, eps=1e-6), nn.LayerNorm(dim, eps=1e-6)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp), nn.GELU(), nn.Linear(mlp, dim))

    def forward(self, x):
        y = self.ln1(x)
        x = x + self.attn(y, y, y, need_weights=False)[0]
        return x + self.mlp(self.ln2(x))


class ViT(nn.Module):
    def __init__(self, size=384, patch=32, dim=768, depth=12):
        super().__init__()
        self.embed = nn.Conv2d(3, dim, patch, patch)
        tokens = (size // patch) ** 2 + 1
        self.cls = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        self.pos = nn.Parameter(torch.randn(1, tokens, dim) * 0.02)
        self.blocks = nn.Sequential(*(ViTBlock(dim) for _ in range(depth)))
        self.norm = nn.LayerNorm(dim, eps=1e-6)
        self.head = nn.Linear(dim, 1000)

    def forward(self, x):
        x = self.embed(x).flatten(2).transpose(1, 2)
        x = torch.cat([self.cls.expand(x.shape[0], -1, -1), x], 1) + self.pos
        x = self.norm(self.blocks(x))
        return F.softmax(self.head(x[:, 0]), dim=-1)


class YOLOv4Tiny(nn.Module):
    """Darknet's yolov4-tiny.cfg: CSP blocks with the channel-half route, two YOLO heads (13x13, 26x26 at 416);
    the detection-output step of ncnn's graph (Yolov3DetectionOutput, decoding and NMS) is not part of it."""

    def __init__(self):
        super().__init__()
        leaky = lambda: nn.LeakyReLU(0.1, inplace=True)  # noqa: E731
        c = lambda i, o, k=3, s=1: cbr(i, o, k, s, act=leaky())  # noqa: E731
        self.l0, self.l1, self.l2 = c(3, 32, 3, 2), c(32, 64, 3, 2), c(64, 64)
        self.l4, self.l5, self.l7 = c(32, 32), c(32, 32), c(64, 64, 1)
        self.l10, self.l12, self.l13, self.l15 = c(128, 128), c(64, 64), c(64, 64), c(128, 128, 1)
        self.l18, self.l20, self.l21, self.l23 = c(256, 256), c(128, 128), c(128, 128), c(256, 256, 1)
        self.l26, self.l27, self.l28 = c(512, 512), c(512, 256, 1), c(256, 512)
        self.head1 = nn.Conv2d(512, 255, 1)
        self.l32, self.l35 = c(256, 128, 1), c(384, 256)
        self.head2 = nn.Conv2d(256, 255, 1)
        self.pool = nn.MaxPool2d(2, 2)

    def csp(self, x, a, b, t):
        half = x[:, x.shape[1] // 2 :]
        ya = a(half)
        yb = b(ya)
        return t(torch.cat([yb, ya], 1))

    def forward(self, x):
        x2 = self.l2(self.l1(self.l0(x)))
        x8 = torch.cat([x2, self.csp(x2, self.l4, self.l5, self.l7)], 1)
        x10 = self.l10(self.pool(x8))
        x16 = torch.cat([x10, self.csp(x10, self.l12, self.l13, self.l15)], 1)
        x18 = self.l18(self.pool(x16))
        x23 = self.csp(x18, self.l20, self.l21, self.l23)
        x24 = torch.cat([x18, x23], 1)
        x27 = self.l27(self.l26(self.pool(x24)))
        out1 = self.head1(self.l28(x27))
        up = F.interpolate(self.l32(x27), scale_factor=2.0, mode="nearest")
        out2 = self.head2(self.l35(torch.cat([up, x23], 1)))
        return out1, out2


# ---- YOLO11 (n, s) ----------------------------------------------------------------------------------------------
def yconv(cin, cout, k=1, s=1, g=1, act=True) -> nn.Sequential:
    """Ultralytics Conv: Conv2d (no bias, 'same' padding) + BatchNorm + SiLU."""
    return cbr(cin, cout, k, s, g=g, act=nn.SiLU() if act else False)


class YBottleneck(nn.Module):
    def __init__(self, cin, cout, shortcut=True, e=0.5):
        super().__init__()
        hidden = int(cout * e)
        self.cv1, self.cv2 = yconv(cin, hidden, 3), yconv(hidden, cout, 3)
        self.add = shortcut and cin == cout

    def forward(self, x):
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class C3k(nn.Module):
    def __init__(self, cin, cout, n=2, shortcut=True, e=0.5):
        super().__init__()
        hidden = int(cout * e)
        self.cv1, self.cv2, self.cv3 = yconv(cin, hidden), yconv(cin, hidden), yconv(2 * hidden, cout)
        self.m = nn.Sequential(*(YBottleneck(hidden, hidden, shortcut, e=1.0) for _ in range(n)))

    def forward(self, x):
        return self.cv3(torch.cat([self.m(self.cv1(x)), self.cv2(x)], 1))


class C3k2(nn.Module):
    def __init__(self, cin, cout, n=1, c3k=False, e=0.5, shortcut=True):
        super().__init__()
        self.c = int(cout * e)
        self.cv1, self.cv2 = yconv(cin, 2 * self.c), yconv((2 + n) * self.c, cout)
        self.m = nn.ModuleList(
            C3k(self.c, self.c, 2, shortcut) if c3k else YBottleneck(self.c, self.c, shortcut) for _ in range(n)
        )

    def forward(self, x):
        y = list(self.cv1(x).chunk(2, 1))
        for m in self.m:
            y.append(m(y[-1]))
        return self.cv2(torch.cat(y, 1))


class SPPF(nn.Module):
    def __init__(self, cin, cout, k=5):
        super().__init__()
        hidden = cin // 2
        self.cv1, self.cv2, self.pool = yconv(cin, hidden), yconv(hidden * 4, cout), nn.MaxPool2d(k, 1, k // 2)

    def forward(self, x):
        y = [self.cv1(x)]
        for _ in range(3):
            y.append(self.pool(y[-1]))
        return self.cv2(torch.cat(y, 1))


class YAttention(nn.Module):
    def __init__(self, dim, heads, attn_ratio=0.5):
        super().__init__()
        self.heads, self.head_dim = heads, dim // heads
        self.key_dim = int(self.head_dim * attn_ratio)
        self.scale = self.key_dim**-0.5
        self.qkv = yconv(dim, dim + 2 * self.key_dim * heads, act=False)
        self.proj = yconv(dim, dim, act=False)
        self.pe = yconv(dim, dim, 3, g=dim, act=False)

    def forward(self, x):
        b, c, h, w = x.shape
        n = h * w
        q, k, v = (
            self.qkv(x)
            .view(b, self.heads, 2 * self.key_dim + self.head_dim, n)
            .split([self.key_dim, self.key_dim, self.head_dim], dim=2)
        )
        attn = ((q.transpose(-2, -1) @ k) * self.scale).softmax(dim=-1)
        y = (v @ attn.transpose(-2, -1)).view(b, c, h, w) + self.pe(v.reshape(b, c, h, w))
        return self.proj(y)


class C2PSA(nn.Module):
    def __init__(self, cin, cout, n=1, e=0.5):
        super().__init__()
        self.c = int(cin * e)
        self.cv1, self.cv2 = yconv(cin, 2 * self.c), yconv(2 * self.c, cin)
        self.attn = nn.ModuleList(YAttention(self.c, self.c // 64) for _ in range(n))
        self.ffn = nn.ModuleList(
            nn.Sequential(yconv(self.c, 2 * self.c), yconv(2 * self.c, self.c, act=False)) for _ in range(n)
        )

    def forward(self, x):
        a, b = self.cv1(x).split((self.c, self.c), dim=1)
        for attn, ffn in zip(self.attn, self.ffn):
            b = b + attn(b)
            b = b + ffn(b)
        return self.cv2(torch.cat([a, b], 1))


class Detect(nn.Module):
    """Decoupled head (box: 2 convs + 1x1 to 4x16 DFL bins; class: 2 depthwise-separable pairs + 1x1), decoded
    as the exported Ultralytics graph decodes it: DFL softmax expectation, distances to boxes, sigmoid scores."""

    def __init__(self, ch, nc=80, reg_max=16, size=640):
        super().__init__()
        self.nc, self.reg_max = nc, reg_max
        c2, c3 = max(16, ch[0] // 4, reg_max * 4), max(ch[0], min(nc, 100))
        self.box = nn.ModuleList(
            nn.Sequential(yconv(x, c2, 3), yconv(c2, c2, 3), nn.Conv2d(c2, 4 * reg_max, 1)) for x in ch
        )
        self.cls = nn.ModuleList(
            nn.Sequential(
                nn.Sequential(yconv(x, x, 3, g=x), yconv(x, c3, 1)),
                nn.Sequential(yconv(c3, c3, 3, g=c3), yconv(c3, c3, 1)),
                nn.Conv2d(c3, nc, 1),
            )
            for x in ch
        )
        self.dfl = nn.Conv2d(reg_max, 1, 1, bias=False).requires_grad_(False)
        self.dfl.weight.data[:] = torch.arange(reg_max, dtype=torch.float).view(1, reg_max, 1, 1)
        anchors, strides = [], []
        for stride in (8, 16, 32):
            n = size // stride
            ys, xs = torch.meshgrid(torch.arange(n) + 0.5, torch.arange(n) + 0.5, indexing="ij")
            anchors.append(torch.stack([xs, ys], -1).view(-1, 2))
            strides.append(torch.full((n * n, 1), float(stride)))
        self.register_buffer("anchors", torch.cat(anchors).t().unsqueeze(0))
        self.register_buffer("strides", torch.cat(strides).t())

    def forward(self, feats):
        b = feats[0].shape[0]
        out = torch.cat(
            [torch.cat([bx(f), cl(f)], 1).view(b, 4 * self.reg_max + self.nc, -1) for f, bx, cl in
             zip(feats, self.box, self.cls)], 2)  # fmt: skip
        box, cls = out.split((4 * self.reg_max, self.nc), 1)
        a = box.shape[-1]
        dist = self.dfl(box.view(b, 4, self.reg_max, a).transpose(2, 1).softmax(1)).view(b, 4, a)
        lt, rb = dist.chunk(2, 1)
        x1y1, x2y2 = self.anchors - lt, self.anchors + rb
        xywh = torch.cat([(x1y1 + x2y2) / 2, x2y2 - x1y1], 1) * self.strides
        return torch.cat([xywh, cls.sigmoid()], 1)


class YOLO11(nn.Module):
    def __init__(self, width: float, depth: float = 0.5, max_channels=1024, size=640):
        super().__init__()
        ch = lambda c: make_divisible(min(c, max_channels) * width, 8)  # noqa: E731
        n = max(round(2 * depth), 1)
        self.b0, self.b1 = yconv(3, ch(64), 3, 2), yconv(ch(64), ch(128), 3, 2)
        self.b2 = C3k2(ch(128), ch(256), n, False, 0.25)
        self.b3 = yconv(ch(256), ch(256), 3, 2)
        self.b4 = C3k2(ch(256), ch(512), n, False, 0.25)
        self.b5 = yconv(ch(512), ch(512), 3, 2)
        self.b6 = C3k2(ch(512), ch(512), n, True)
        self.b7 = yconv(ch(512), ch(1024), 3, 2)
        self.b8 = C3k2(ch(1024), ch(1024), n, True)
        self.b9 = SPPF(ch(1024), ch(1024))
        self.b10 = C2PSA(ch(1024), ch(1024), n)
        self.h13 = C3k2(ch(1024) + ch(512), ch(512), n, False)
        self.h16 = C3k2(ch(512) + ch(512), ch(256), n, False)
        self.h17 = yconv(ch(256), ch(256), 3, 2)
        self.h19 = C3k2(ch(256) + ch(512), ch(512), n, False)
        self.h20 = yconv(ch(512), ch(512), 3, 2)
        self.h22 = C3k2(ch(512) + ch(1024), ch(1024), n, True)
        self.detect = Detect([ch(256), ch(512), ch(1024)], size=size)

    def forward(self, x):
        up = lambda t: F.interpolate(t, scale_factor=2.0, mode="nearest")  # noqa: E731
        p4 = self.b4(self.b3(self.b2(self.b1(self.b0(x)))))
        p6 = self.b6(self.b5(p4))
        p10 = self.b10(self.b9(self.b8(self.b7(p6))))
        h13 = self.h13(torch.cat([up(p10), p6], 1))
        h16 = self.h16(torch.cat([up(h13), p4], 1))
        h19 = self.h19(torch.cat([self.h17(h16), h13], 1))
        h22 = self.h22(torch.cat([self.h20(h19), p10], 1))
        return self.detect([h16, h19, h22])


# name: (builder, input NCHW, published parameter count or None)
MODELS: Dict[str, Tuple[Callable[[], nn.Module], Tuple[int, int, int, int], Optional[float]]] = {
    "squeezenet": (SqueezeNet11, (1, 3, 227, 227), 1.235e6),
    "mobilenet": (mobilenet_v1, (1, 3, 224, 224), 4.23e6),
    "mobilenet_v2": (mobilenet_v2, (1, 3, 224, 224), 3.5e6),
    "mobilenet_v3": (mobilenet_v3_large, (1, 3, 224, 224), 5.48e6),
    "shufflenet_v2": (shufflenet_v2, (1, 3, 224, 224), 2.28e6),
    "mnasnet": (mnasnet, (1, 3, 224, 224), 4.38e6),
    "efficientnet_b0": (efficientnet_b0, (1, 3, 224, 224), 5.29e6),
    "regnety_400m": (regnety_400m, (1, 3, 224, 224), 4.34e6),
    "resnet18": (lambda: resnet(Basic, [2, 2, 2, 2]), (1, 3, 224, 224), 11.69e6),
    "resnet50": (lambda: resnet(Bottleneck, [3, 4, 6, 3]), (1, 3, 224, 224), 25.56e6),
    "googlenet": (googlenet, (1, 3, 224, 224), 7.0e6),
    "alexnet": (AlexNet, (1, 3, 227, 227), 61.0e6),
    "vision_transformer": (ViT, (1, 3, 384, 384), 88.2e6),
    "yolov4-tiny": (YOLOv4Tiny, (1, 3, 416, 416), 6.06e6),
    "yolo11n": (lambda: YOLO11(0.25), (1, 3, 640, 640), 2.6e6),
    "yolo11s": (lambda: YOLO11(0.50), (1, 3, 640, 640), 9.4e6),
}


def build(name: str, seed: int = 0) -> nn.Module:
    builder, _, _ = MODELS[name]
    torch.manual_seed(seed)
    model = builder()
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 1.5)
        elif isinstance(m, nn.Conv2d) and m is not getattr(getattr(model, "detect", None), "dfl", None):
            nn.init.kaiming_uniform_(m.weight, a=math.sqrt(5))
    return model.eval()


def parameters(model: nn.Module) -> int:
    return sum(p.numel() for name, p in model.named_parameters() if not name.endswith("dfl.weight"))
