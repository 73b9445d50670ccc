#!/usr/bin/python3
"""An independent PyTorch implementation of the paper's network (Xia et al., ECCV 2022, Sec. 3.2),
written from the paper and train/include/cvml/train/model.hpp's description, not from cvml's code.
Used by tests/train/test_trainer.cpp: it loads cvml's exported state dict and inputs, runs the
network in eval mode and writes its heat maps back for comparison.

    reference_net.py WEIGHTS INPUTS OUTPUT L N HEADS FUSION [DECODER_NORM [ENCODER_NORM [SUBPIXELS]]]
DECODER_NORM: none (default) or batch: a batch norm (eval mode: the running statistics, eps 1e-5)
after each decoder conv but the last, before its ReLU (model.hpp's decoder_norm). ENCODER_NORM: the
same after every VGG16 conv (vgg16_bn's layout; encoder_norm). SUBPIXELS k: 1 (default), or the
output_subpixels of model.hpp: the last conv's k * k channels through PyTorch's pixel_shuffle into a
kL x kL map.
INPUTS: a torch.save'd dict {"ground": [B,3,H,W], "satellite": [B,3,L,L]}; OUTPUT gets
{"heatmap": [B,kL,kL], "matching": [B,N,N]}.
"""
import math, sys

import torch
import torch.nn.functional as F

weights_path, inputs_path, output_path = sys.argv[1:4]
L, N, HEADS = int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6])
FUSION = sys.argv[7]
DECODER_NORM = sys.argv[8] if len(sys.argv) > 8 else "none"
ENCODER_NORM = sys.argv[9] if len(sys.argv) > 9 else "none"
SUBPIXELS = int(sys.argv[10]) if len(sys.argv) > 10 else 1
W = torch.load(weights_path)
x = torch.load(inputs_path)


def norm(name, h, kind):
    if kind == "none":
        return h
    return F.batch_norm(h, W[name + ".running_mean"], W[name + ".running_var"], W[name + ".weight"],
                        W[name + ".bias"], training=False, eps=1e-5)


def vgg(prefix, img):
    """conv1_1..conv5_3 with ReLU; 2x2 max pools between the five blocks; returns block outputs."""
    layers = [2, 2, 3, 3, 3]
    out, h = [], img
    for b, n in enumerate(layers):
        if b:
            h = F.max_pool2d(h, 2)
        for j in range(n):
            name = f"{prefix}.conv{b + 1}_{j + 1}"
            h = F.conv2d(h, W[name + ".weight"], W[name + ".bias"], padding=1)
            h = F.relu(norm(f"{prefix}.norm{b + 1}_{j + 1}", h, ENCODER_NORM))
        out.append(h)
    return out


def safa(prefix, feat):
    """Spatial-aware aggregation: per head an attention over positions from the channel mean."""
    B, C, h, w = feat.shape
    flat = feat.reshape(B, C, h * w)
    stat = flat.mean(dim=1)  # B x hw
    descs = []
    for k in range(HEADS):
        a = stat @ W[prefix + ".w1"][k].t() + W[prefix + ".b1"][k]
        a = a @ W[prefix + ".w2"][k].t() + W[prefix + ".b2"][k]  # B x hw
        descs.append(torch.bmm(flat, a.unsqueeze(2)).squeeze(2))  # B x C
    return torch.cat(descs, dim=1)


with torch.no_grad():
    g = vgg("vgg_ground", x["ground"])
    s = vgg("vgg_sat", x["satellite"])
    gd = F.normalize(safa("safa_ground", F.max_pool2d(g[4], 2)), dim=1)
    B, C, S5, _ = s[4].shape
    cell = S5 // N
    cells = []
    for i in range(N):
        for j in range(N):
            patch = s[4][:, :, i * cell:(i + 1) * cell, j * cell:(j + 1) * cell]
            cells.append(F.normalize(safa("safa_sat", patch), dim=1))
    sd = torch.stack(cells, dim=1).reshape(B, N, N, -1)  # row-major cells
    matching = (sd * gd[:, None, None, :]).sum(-1)
    parts = []
    if FUSION != "M":
        parts.append(sd.permute(0, 3, 1, 2))
    if FUSION != "S+G":
        parts.append(matching.unsqueeze(1))
    if FUSION in ("S+G", "S+M+G"):
        parts.append(gd[:, :, None, None].expand(-1, -1, N, N))
    h = torch.cat(parts, dim=1)
    stages = int(round(math.log2(L // N)))
    for st in range(stages):
        level = stages - 1 - st  # output is L / 2^level
        h = F.relu(F.conv_transpose2d(h, W[f"stage{st}_up.weight"], W[f"stage{st}_up.bias"], stride=2, padding=1,
                                      output_padding=1))
        if level <= 4:
            h = torch.cat([h, s[level]], dim=1)
        h = F.conv2d(h, W[f"stage{st}_conv1.weight"], W[f"stage{st}_conv1.bias"], padding=1)
        h = F.relu(norm(f"stage{st}_norm1", h, DECODER_NORM))
        h = F.conv2d(h, W[f"stage{st}_conv2.weight"], W[f"stage{st}_conv2.bias"], padding=1)
        if st + 1 < stages:
            h = F.relu(norm(f"stage{st}_norm2", h, DECODER_NORM))
    logits = F.pixel_shuffle(h, SUBPIXELS).squeeze(1)
    heat = torch.softmax(logits.reshape(B, -1), dim=1).reshape(B, SUBPIXELS * L, SUBPIXELS * L)
    torch.save({"heatmap": heat, "matching": matching}, output_path)
