#!/usr/bin/env python3
"""The PyTorch peer of `autojoin bench step`: the same two PilotNet graphs and step, on the CPU.

Standard: encoder + head, L1 loss. AutoJoin: + decoder, loss = 1 * MSE(reconstruction, clean)
+ 10 * L1(angle, label). Both: one forward, one backward, one Adam step (lr 1e-3) per step on a
fixed random batch of 3x66x200 images in [0, 1), as `bench step` times it.

    pip install torch
    python3 benches/peers/pytorch_step.py --batch-size 124 --threads 2 --reps 9

Prints one line per graph (median ms/step and img/s) and, with --json, one JSON object. Not part
of the tests or CI: it is the side-by-side figure docs/performance.md compares against.
"""
import argparse
import json
import resource
import statistics
import time

import torch
from torch import nn


def encoder():
    # PilotNet (src/nn/mod.rs): five convs, ELU after each, fc1 100, fc2 50, ELU after each.
    return nn.Sequential(
        nn.Conv2d(3, 24, 5, 2), nn.ELU(),
        nn.Conv2d(24, 36, 5, 2), nn.ELU(),
        nn.Conv2d(36, 48, 5, 2), nn.ELU(),
        nn.Conv2d(48, 64, 3, 1), nn.ELU(),
        nn.Conv2d(64, 64, 3, 1), nn.ELU(),
        nn.Flatten(),
        nn.Linear(1152, 100), nn.ELU(),
        nn.Linear(100, 50), nn.ELU(),
    )


def head():
    return nn.Sequential(nn.Linear(50, 10), nn.ELU(), nn.Linear(10, 1))


def decoder():
    # fc 50 -> 64x5x13, ReLU, four stride-2 ConvTranspose2d to 3x66x200, Sigmoid.
    return nn.Sequential(
        nn.Linear(50, 64 * 5 * 13), nn.ReLU(), nn.Unflatten(1, (64, 5, 13)),
        nn.ConvTranspose2d(64, 32, 3, 2, padding=(1, 1)), nn.ReLU(),
        nn.ConvTranspose2d(32, 16, 3, 2, padding=(1, 1)), nn.ReLU(),
        nn.ConvTranspose2d(16, 8, 3, 2, padding=(1, 0)), nn.ReLU(),
        nn.ConvTranspose2d(8, 3, 3, 2, padding=(1, 0), output_padding=(1, 1)), nn.Sigmoid(),
    )


def step_fn(graph, batch):
    torch.manual_seed(3)
    images = torch.rand(batch, 3, 66, 200)
    labels = torch.rand(batch, 1) * 2 - 1
    enc, hd = encoder(), head()
    modules = [enc, hd]
    dec = None
    if graph == "autojoin":
        dec = decoder()
        modules.append(dec)
    params = [p for m in modules for p in m.parameters()]
    opt = torch.optim.Adam(params, lr=1e-3)

    def step():
        opt.zero_grad(set_to_none=True)
        z = enc(images)
        loss = 10.0 * (hd(z) - labels).abs().mean() if dec is not None else (hd(z) - labels).abs().mean()
        if dec is not None:
            loss = loss + ((dec(z) - images) ** 2).mean()
        loss.backward()
        opt.step()

    return step


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-size", type=int, default=124)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: PyTorch's)")
    parser.add_argument("--reps", type=int, default=9)
    parser.add_argument("--graphs", default="standard,autojoin")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    graphs = args.graphs.split(",")
    steps = {g: step_fn(g, args.batch_size) for g in graphs}
    for step in steps.values():
        step()  # warm-up: oneDNN picks and caches its kernels
    samples = {g: [] for g in graphs}
    # Rep by rep, so that a slow spell of a shared machine hits the graphs alike.
    for _ in range(args.reps):
        for g, step in steps.items():
            start = time.perf_counter()
            step()
            samples[g].append(time.perf_counter() - start)
    report = {
        "peer": f"pytorch {torch.__version__}",
        "threads": torch.get_num_threads(),
        "batch_size": args.batch_size,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
    for g in graphs:
        seconds = statistics.median(samples[g])
        report[g] = {"ms": seconds * 1e3, "img_per_s": args.batch_size / seconds}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"{report['peer']}, {report['threads']} threads, batch {args.batch_size}, peak RSS {report['peak_rss_mib']:.0f} MiB")
        for g in graphs:
            print(f"{g:<10} {report[g]['ms']:>9.1f} ms/step {report[g]['img_per_s']:>9.1f} img/s")


if __name__ == "__main__":
    main()
