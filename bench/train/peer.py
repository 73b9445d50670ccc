#!/usr/bin/python3
"""The peer for bench/train.sh: the same network in PyTorch eager mode (Debian's python3-torch),
vectorised as a PyTorch user would write it, starting from cvml's own initial weights, trained on
the same synthetic inputs with the same loss and Adam. Prints one JSON line with the step time.

    peer.py WEIGHTS L N BATCH THREADS STEPS GROUND_H GROUND_W [channels_last]

channels_last: the weights and inputs in torch.channels_last, what a PyTorch user does for CPU
speed in one line each (cvml's network runs NHWC on CPU; bench/train.sh's worst-case peer).
"""
import json, math, sys, time

import torch
import torch.nn.functional as F

path = sys.argv[1]
L, N, B, T, STEPS, GH, GW = (int(v) for v in sys.argv[2:9])
CL = len(sys.argv) > 9 and sys.argv[9] == "channels_last"
FMT = torch.channels_last if CL else torch.contiguous_format
torch.set_num_threads(T)
P = torch.nn.ParameterDict({k.replace(".", "__"): torch.nn.Parameter(v) for k, v in torch.load(path).items()})
HEADS = P["safa_sat__w1"].shape[0]
for q in P.values():
    if q.dim() == 4:
        q.data = q.data.contiguous(memory_format=FMT)


def p(name):
    return P[name.replace(".", "__")]


def encoder(prefix, x, training):
    feats = []
    for block, n in enumerate((2, 2, 3, 3, 3), start=1):
        if block > 1:
            x = F.max_pool2d(x, 2)
        for j in range(1, n + 1):
            x = F.relu(F.conv2d(x, p(f"{prefix}.conv{block}_{j}.weight"), p(f"{prefix}.conv{block}_{j}.bias"), padding=1))
        if block >= 4:
            x = F.dropout(x, 0.2, training)
        feats.append(x)
    return feats


def aggregate(prefix, x):
    flat = x.flatten(2)                                                   # B C P
    a = torch.einsum("bp,hqp->bhq", flat.mean(1), p(prefix + ".w1")) + p(prefix + ".b1")
    a = torch.einsum("bhq,hpq->bhp", a, p(prefix + ".w2")) + p(prefix + ".b2")
    return torch.einsum("bcp,bhp->bhc", flat, a).flatten(1)


def forward(ground, sat, training):
    g = encoder("vgg_ground", ground, training)
    s = encoder("vgg_sat", sat, training)
    gd = F.normalize(aggregate("safa_ground", F.max_pool2d(g[4], 2)), dim=1)
    b, c, side, _ = s[4].shape
    k = side // N
    cells = s[4].unfold(2, k, k).unfold(3, k, k)                          # B C N N k k
    cells = cells.permute(0, 2, 3, 1, 4, 5).reshape(b * N * N, c, k, k)
    sd = F.normalize(aggregate("safa_sat", cells), dim=1).view(b, N, N, -1)
    m = torch.einsum("bd,bijd->bij", gd, sd)
    h = torch.cat([sd.permute(0, 3, 1, 2), m.unsqueeze(1)], 1)
    n_up = int(round(math.log2(L // N)))
    for i in range(n_up):
        h = F.relu(F.conv_transpose2d(h, p(f"stage{i}_up.weight"), p(f"stage{i}_up.bias"), stride=2, padding=1,
                                      output_padding=1))
        lvl = n_up - 1 - i
        if lvl < 5:
            h = torch.cat([h, s[lvl]], 1)
        h = F.relu(F.conv2d(h, p(f"stage{i}_conv1.weight"), p(f"stage{i}_conv1.bias"), padding=1))
        h = F.conv2d(h, p(f"stage{i}_conv2.weight"), p(f"stage{i}_conv2.bias"), padding=1)
        h = F.relu(h) if i + 1 < n_up else h
    return h[:, 0], m


torch.manual_seed(0)
ground, sat = torch.randn(B, 3, GH, GW), torch.randn(B, 3, L, L)
ground, sat = ground.contiguous(memory_format=FMT), sat.contiguous(memory_format=FMT)
c = torch.arange(L, dtype=torch.float32) + 0.5
cx = torch.linspace(L * 0.3, L * 0.7, B).view(B, 1, 1)
target = torch.exp(-((c.view(1, 1, L) - cx) ** 2 + (c.view(1, L, 1) - cx) ** 2) / (2 * 16.0 * (L / 512) ** 2))
target = target / target.sum((1, 2), keepdim=True)
weights = F.max_pool2d(target.unsqueeze(1), L // N).squeeze(1)
weights = weights * (weights >= 1e-2)
weights = weights / weights.flatten(1).sum(1).view(B, 1, 1)
opt = torch.optim.Adam(P.parameters(), lr=1e-4)
total = fwd = bwd = 0.0
for s in range(-2, STEPS):
    t0 = time.perf_counter()
    logits, m = forward(ground, sat, True)
    l_out = -(target.flatten(1) * torch.log_softmax(logits.flatten(1), 1)).sum(1).mean()
    l_sim = -(weights.flatten(1) * torch.log_softmax(m.flatten(1) / 0.1, 1)).sum(1).mean()
    loss = l_out + 1e4 * l_sim
    t1 = time.perf_counter()
    opt.zero_grad()
    loss.backward()
    t2 = time.perf_counter()
    opt.step()
    if s >= 0:
        total += time.perf_counter() - t0
        fwd += t1 - t0
        bwd += t2 - t1
print(json.dumps({"side": "pytorch", "memory_format": "channels_last" if CL else "nchw", "L": L, "N": N, "batch": B, "threads": T, "step_s": round(total / STEPS, 4), "forward_s": round(fwd / STEPS, 4), "backward_s": round(bwd / STEPS, 4),
                  "last_loss": round(loss.item(), 4)}))
