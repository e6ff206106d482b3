"""Frames per second of the snapshot renderer and cost of the kymograph line (docs/model.md section 8).

    python scripts/bench_render.py [--grains 1000] [--width 1024] [--repeats 50] [--arrows]

A random polydisperse packing at area fraction 0.8 in a sheared square cell;
prints the best of five timing rounds after one compile-and-warm-up render.
"""

import argparse
import time

import numpy as np

from activegran.frame import Box, Frame
from activegran.render.kymograph import kymograph_line
from activegran.render.raster import SnapshotRenderer


def random_frame(grains: int, seed: int = 1) -> Frame:
    rng = np.random.default_rng(seed)
    diameter = rng.uniform(0.8, 1.2, grains)
    side = np.sqrt(np.sum(np.pi * diameter**2 / 4) / 0.8)
    return Frame(
        position=rng.uniform(-side / 2, side / 2, (grains, 2)),
        diameter=diameter,
        box=Box(side, side, 0.3 * side),
        delta_z=rng.uniform(-3, 3, grains),
        theta=rng.uniform(0, 2 * np.pi, grains),
    )


def best_seconds(function, repeats: int, rounds: int = 5) -> float:
    best = np.inf
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(repeats):
            function()
        best = min(best, (time.perf_counter() - start) / repeats)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grains", type=int, default=1000)
    parser.add_argument("--width", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--arrows", action="store_true")
    arguments = parser.parse_args()

    frame = random_frame(arguments.grains)
    start = time.perf_counter()
    renderer = SnapshotRenderer(arguments.width, arrows=arguments.arrows)
    picture = renderer.render(frame)
    print(f"first render (compile + warm-up): {time.perf_counter() - start:.2f} s")
    seconds = best_seconds(lambda: renderer.render(frame), arguments.repeats)
    print(
        f"render N={arguments.grains} {picture.shape[1]}x{picture.shape[0]} px"
        f"{' with arrows' if arguments.arrows else ''}: "
        f"{seconds * 1e3:.1f} ms/frame = {1 / seconds:.0f} fps"
    )
    kymograph_seconds = best_seconds(lambda: kymograph_line(frame, arguments.width), 200)
    print(f"kymograph_line width={arguments.width}: {kymograph_seconds * 1e6:.0f} us")


if __name__ == "__main__":
    main()
