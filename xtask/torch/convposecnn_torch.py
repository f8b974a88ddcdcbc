#!/usr/bin/env python3
"""ConvPoseCNN in PyTorch, layer for layer as crates/convposecnn-model, timed on the CPU.

The network, losses and optimiser mirror the Candle model so that `cargo xtask bench-torch` can
time both side by side:

- VGG16 `features[:30]`: 13 3x3 convs with ReLU, 2x2 max-pools after conv1_2, conv2_2, conv3_3
  and conv4_3, no pool5; conv4_3 (stride 8) and conv5_3 (stride 16) feed the heads.
- Three heads, each conv4 embedding + x2-upsampled conv5 embedding, sum, dropout (keep 0.5 in
  training), x8 upsampling, score conv:
  segmentation 1x1, 64 units, ReLU, 22 ReLU'd scores; vertex 1x1, 128 units, linear, 66 outputs;
  quaternion 3x3, 64 units, ReLU embeddings, linear 88 outputs.
- Upsampling is PoseCNN's fixed bilinear transposed convolution (kernel 2s, stride s, SAME
  padding, channel-diagonal, not learned), so border samples are attenuated, as in the model crate;
  by default it runs as the equivalent, faster interpolation with a border attenuation.
- Losses: mean softmax cross-entropy over all pixels, PoseCNN's weighted smooth-L1 vertex loss,
  Qloss on ground-truth object pixels; SGD with momentum 0.9 and weight decay 1e-4 over every
  parameter, as `convposecnn bench` trains.

Prints one JSON object with median seconds of the forward pass (eval mode, no_grad, batch 1) and
of a training step (forward, backward, SGD step) after one untimed warm-up of each.
"""

import argparse
import json
import resource
import math
import os
import statistics
import sys
import time

import torch
import torch.nn.functional as F
from torch import nn

# torchvision indices, input and output channels of the 13 VGG16 convs at full width.
VGG16_CONVS = [
    (0, 3, 64), (2, 64, 64),
    (5, 64, 128), (7, 128, 128),
    (10, 128, 256), (12, 256, 256), (14, 256, 256),
    (17, 256, 512), (19, 512, 512), (21, 512, 512),
    (24, 512, 512), (26, 512, 512), (28, 512, 512),
]
POOLED_AFTER = {2, 7, 14, 21}
CONV4_3 = 21

# Widths of the presets (ModelConfig::ycb_video and ModelConfig::small).
PRESETS = {
    "full": {"divisor": 1, "seg_units": 64, "vertex_units": 128, "quat_units": 64},
    "small": {"divisor": 4, "seg_units": 16, "vertex_units": 32, "quat_units": 16},
}
NUM_CLASSES = 22
DROPOUT_KEEP = 0.5
# PoseCNN's BGR pixel means on the 0..255 scale; inputs are divided by 255 (normalise_rgb_u8).
PIXEL_MEANS_BGR = (102.9801, 115.9465, 122.7717)
SEG_SCORE_INIT_BIAS = 0.01
QLOSS_EPSILON = 1e-4
NORM_EPSILON = 1e-12
DENOMINATOR_EPSILON = 1e-10
SMOOTH_L1_KNEE = 1.0
SGD = {"lr": 1e-3, "momentum": 0.9, "weight_decay": 1e-4}
UPSAMPLE_MODES = ("interpolate", "deconv")


def bilinear_kernel_1d(factor):
    """PoseCNN's 1-D transposed-conv factor of size 2s: [0.25, 0.75, 0.75, 0.25] for s = 2."""
    centre = factor - 0.5
    return torch.tensor([1.0 - abs(i - centre) / factor for i in range(2 * factor)])


class FixedBilinearUpsample(nn.Module):
    """PoseCNN's fixed bilinear x`factor` upsampling (transposed conv, kernel 2s, stride s, SAME).

    `deconv` runs that channel-diagonal transposed conv with a frozen kernel. `interpolate`, the
    default and the faster, gives the same result: `F.interpolate` (half-pixel, border replicated)
    times a constant border attenuation, because along each axis an outermost output reads one
    real input and one zero, so it is the replicated value scaled by that real tap's weight.
    """

    def __init__(self, channels, factor, mode):
        super().__init__()
        k = bilinear_kernel_1d(factor)
        kernel = torch.outer(k, k).expand(channels, 1, 2 * factor, 2 * factor).contiguous()
        self.register_buffer("kernel", kernel)
        self.factor = factor
        self.channels = channels
        self.mode = mode
        self.attenuation = {}

    def forward(self, x):
        if self.mode == "deconv":
            return F.conv_transpose2d(
                x, self.kernel, stride=self.factor, padding=self.factor // 2, groups=self.channels
            )
        h, w = x.shape[-2:]
        if (h, w) not in self.attenuation:
            rows = two_tap_matrix(h, self.factor).sum(1)
            cols = two_tap_matrix(w, self.factor).sum(1)
            self.attenuation[(h, w)] = torch.outer(rows, cols).to(x.dtype)
        up = F.interpolate(x, scale_factor=self.factor, mode="bilinear", align_corners=False)
        return up * self.attenuation[(h, w)]


def two_tap_matrix(n, factor):
    """[n*s, n]: output o reads the input at (o + 0.5)/s - 0.5, samples outside count as zero."""
    m = torch.zeros(n * factor, n)
    for o in range(n * factor):
        src = (o + 0.5) / factor - 0.5
        i0 = math.floor(src)
        for i, weight in ((i0, 1.0 - (src - i0)), (i0 + 1, src - i0)):
            if 0 <= i < n:
                m[o, i] += weight
    return m


def same_conv(c_in, c_out, k):
    conv = nn.Conv2d(c_in, c_out, k, padding=k // 2)
    nn.init.kaiming_normal_(conv.weight, nonlinearity="relu")
    nn.init.zeros_(conv.bias)
    return conv


class DenseBranch(nn.Module):
    """conv4 embed + up2(conv5 embed), dropout, up8, score conv (the model crate's DenseBranch)."""

    def __init__(self, in_channels, units, out_channels, kernel, embed_relu, score_relu, upsample):
        super().__init__()
        self.conv4_embed = same_conv(in_channels, units, kernel)
        self.conv5_embed = same_conv(in_channels, units, kernel)
        self.score = same_conv(units, out_channels, kernel)
        self.up2 = FixedBilinearUpsample(units, 2, upsample)
        self.up8 = FixedBilinearUpsample(units, 8, upsample)
        self.embed_relu = embed_relu
        self.score_relu = score_relu

    def forward(self, conv4_3, conv5_3):
        act = F.relu if self.embed_relu else (lambda t: t)
        summed = self.up2(act(self.conv5_embed(conv5_3))) + act(self.conv4_embed(conv4_3))
        summed = F.dropout(summed, p=1.0 - DROPOUT_KEEP, training=self.training)
        scores = self.score(self.up8(summed))
        return F.relu(scores) if self.score_relu else scores


class ConvPoseCnn(nn.Module):
    def __init__(self, preset, upsample):
        super().__init__()
        p = PRESETS[preset]
        d = p["divisor"]
        self.features = nn.ModuleDict()
        for index, c_in, c_out in VGG16_CONVS:
            c_in = c_in if index == 0 else c_in // d
            self.features[str(index)] = same_conv(c_in, c_out // d, 3)
        feat = 512 // d
        up = upsample
        self.segmentation = DenseBranch(feat, p["seg_units"], NUM_CLASSES, 1, True, True, up)
        self.vertex = DenseBranch(feat, p["vertex_units"], 3 * NUM_CLASSES, 1, False, False, up)
        self.quaternion = DenseBranch(feat, p["quat_units"], 4 * NUM_CLASSES, 3, True, False, up)
        # Small N(0, 0.001) output convs and a positive segmentation bias (initialise_seeded).
        for branch in (self.segmentation, self.vertex, self.quaternion):
            nn.init.normal_(branch.score.weight, std=1e-3)
        nn.init.constant_(self.segmentation.score.bias, SEG_SCORE_INIT_BIAS)

    def forward(self, images):
        x = images
        conv4_3 = None
        for index, _, _ in VGG16_CONVS:
            x = F.relu(self.features[str(index)](x))
            if index == CONV4_3:
                conv4_3 = x
            if index in POOLED_AFTER:
                x = F.max_pool2d(x, 2)
        return (
            self.segmentation(conv4_3, x),
            self.vertex(conv4_3, x),
            self.quaternion(conv4_3, x),
        )


def normalise_rgb_u8(rgb):
    """RGB u8 [B, 3, H, W] -> BGR, /255, minus the means / 255 (the model crate's input)."""
    means = torch.tensor(PIXEL_MEANS_BGR).view(1, 3, 1, 1)
    return (rgb.flip(1).float() - means) / 255.0


def bench_targets(batch, h, w):
    """The targets of `convposecnn bench`: classes 1 and 2 side by side in the upper middle."""
    label = torch.zeros(batch, h, w, dtype=torch.long)
    label[:, h // 4 : h // 2, w // 4 : w // 2] = 1
    label[:, h // 4 : h // 2, w // 2 : 3 * w // 4] = 2
    fg = (label > 0).float().unsqueeze(1)
    vertex = torch.cat([fg * 0.6, fg * 0.8, fg * 0.0], 1)
    quaternion = torch.cat([fg, fg * 0, fg * 0, fg * 0], 1)
    return {"label": label, "vertex": vertex, "vertex_weight": fg * 10.0, "quaternion": quaternion}


def gather_class_channels(pred, label, k):
    """[B, k*C, H, W] and [B, H, W] -> the k channels of each pixel's class, [B, k, H, W]."""
    b, kc, h, w = pred.shape
    index = label.view(b, 1, 1, h, w).expand(b, 1, k, h, w)
    return pred.view(b, kc // k, k, h, w).gather(1, index).squeeze(1)


def losses(outputs, t):
    seg_logits, vertex, quaternion = outputs
    seg = F.cross_entropy(seg_logits, t["label"])
    diff = (gather_class_channels(vertex, t["label"], 3) - t["vertex"]) * t["vertex_weight"]
    absd = diff.abs()
    clipped = absd.clamp(max=SMOOTH_L1_KNEE)
    smooth = 0.5 * clipped * clipped + (absd - clipped)
    vert = smooth.sum() / (3.0 * t["vertex_weight"].sum() + DENOMINATOR_EPSILON)
    q = gather_class_channels(quaternion, t["label"], 4)
    q = q / (q.pow(2).sum(1, keepdim=True) + NORM_EPSILON).sqrt()
    dot = (q * t["quaternion"]).sum(1, keepdim=True).abs()
    per_pixel = torch.log(1.0 + QLOSS_EPSILON - dot)
    mask = (t["label"] > 0).float().unsqueeze(1)
    rot = (per_pixel * mask).sum() / (mask.sum() + DENOMINATOR_EPSILON)
    return seg + vert + rot


def timed(fn, repeats):
    fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return samples


def check_upsampling():
    """The transposed conv must equal the half-pixel two-tap formula of the model crate."""
    for factor, h, w in ((2, 5, 6), (8, 4, 3)):
        x = torch.randn(1, 3, h, w)
        expected = two_tap_matrix(h, factor) @ x @ two_tap_matrix(w, factor).T
        for mode in UPSAMPLE_MODES:
            err = (FixedBilinearUpsample(3, factor, mode)(x) - expected).abs().max().item()
            if err > 1e-5:
                sys.exit(f"{mode} upsampling x{factor} differs from the two-tap formula by {err}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=sorted(PRESETS), default="full")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--batch", type=int, default=2, help="images per training step")
    ap.add_argument("--frames", type=int, default=3, help="timed forward passes")
    ap.add_argument("--train-iters", type=int, default=3, help="timed training steps")
    ap.add_argument("--threads", type=int, default=os.cpu_count(), help="intra-op threads")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--upsample",
        choices=UPSAMPLE_MODES,
        default="interpolate",
        help="how the fixed bilinear upsampling runs (both give the same values)",
    )
    args = ap.parse_args()
    if args.width % 16 or args.height % 16:
        sys.exit(f"width and height must be multiples of 16, got {args.width}x{args.height}")

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    check_upsampling()
    model = ConvPoseCnn(args.preset, args.upsample)
    h, w = args.height, args.width
    rgb = torch.randint(0, 256, (1, 3, h, w), dtype=torch.uint8)

    model.eval()

    def forward():
        with torch.no_grad():
            model(normalise_rgb_u8(rgb))

    forward_samples = timed(forward, args.frames)

    model.train()
    batch = rgb.expand(args.batch, 3, h, w)
    targets = bench_targets(args.batch, h, w)
    optimizer = torch.optim.SGD(model.parameters(), **SGD)

    def train_step():
        optimizer.zero_grad(set_to_none=True)
        loss = losses(model(normalise_rgb_u8(batch)), targets)
        loss.backward()
        optimizer.step()

    train_samples = timed(train_step, args.train_iters)
    print(
        json.dumps(
            {
                "framework": f"torch {torch.__version__}",
                "threads": torch.get_num_threads(),
                "preset": args.preset,
                "width": w,
                "height": h,
                "batch": args.batch,
                "upsample": args.upsample,
                "forward_s": statistics.median(forward_samples),
                "train_step_s": statistics.median(train_samples),
                # The process's peak resident memory (KiB on Linux): forward, then training.
                "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                "forward_samples_s": forward_samples,
                "train_step_samples_s": train_samples,
            }
        )
    )


if __name__ == "__main__":
    main()
