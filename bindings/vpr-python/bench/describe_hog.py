"""HOG `describe` from Python on numpy arrays, per image, to set beside the Rust benchmark
`cargo bench -p vpr-descriptors --bench hog -- describe` (docs/benchmarks.md): the same seeded
512x512 image, described on one thread (RAYON_NUM_THREADS=1, set before the module starts its
pool), one image per call and 64 per call.

    RAYON_NUM_THREADS=1 python bindings/vpr-python/bench/describe_hog.py [--runs 1000]
"""

import argparse
import os
import statistics
import time

import numpy as np

import vpr_toolkit as vt


def bench_image(size: int, seed: int) -> np.ndarray:
    """The image of `benches/hog.rs`: smooth gradients plus xorshift noise, pixel by pixel in
    row order as `RgbImage::from_fn` makes it."""
    mask = (1 << 64) - 1
    state = seed
    out = np.empty((size, size, 3), np.uint8)
    for y in range(size):
        for x in range(size):
            state ^= (state << 13) & mask
            state ^= state >> 7
            state ^= (state << 17) & mask
            base = (x * 3 + y * 5) // 4 + ((x * y) >> 6)
            out[y, x] = [(base + ((state >> s) & 31)) % 256 for s in (0, 8, 16)]
    return out


def per_image_ms(call, images: list, runs: int) -> tuple[float, float]:
    """Median and minimum milliseconds per image over `runs` calls of `call(images)`."""
    call(images)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        call(images)
        times.append((time.perf_counter() - start) * 1e3 / len(images))
    return statistics.median(times), min(times)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=1000)
    args = parser.parse_args()
    if os.environ.get("RAYON_NUM_THREADS") != "1":
        print("note: RAYON_NUM_THREADS is not 1; the Rust benchmark runs on one thread")
    hog = vt.Technique("hog", size=512)
    image = bench_image(512, 7)
    one = per_image_ms(hog.describe, [image], args.runs)
    many = per_image_ms(hog.describe, [image] * 64, max(1, args.runs // 64))
    print(f"hog describe 512x512 from numpy, 1 per call:  median {one[0]:.3f} ms, min {one[1]:.3f} ms")
    print(f"hog describe 512x512 from numpy, 64 per call: median {many[0]:.3f} ms, min {many[1]:.3f} ms per image")


if __name__ == "__main__":
    main()
