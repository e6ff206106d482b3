"""The contact law's pair loop in float32 against float64 (Taichi CPU, one thread): how much
faster is the arithmetic alone?  docs/performance.md, "float32".

    python scripts/bench_precision.py 64; python scripts/bench_precision.py 32   # alternate

A stand-alone kernel, not the engine: 8000 grains at random in a square, each with its 8
nearest partners, the normal and tangential forces of the law with the Coulomb cut, the whole
kernel in ``default_fp`` of the given width; prints the best of 7 rounds of 200 steps in ns a
grain-step.
"""

import argparse
import time

import numpy as np
import taichi as ti
from scipy.spatial import cKDTree

N, C = 8000, 8


def main(bits: str) -> None:
    fp = ti.f32 if bits == "32" else ti.f64
    dtype = np.float32 if bits == "32" else np.float64
    ti.init(arch=ti.cpu, default_fp=fp, cpu_max_num_threads=1, fast_math=True,
            offline_cache=False)
    rng = np.random.default_rng(1)
    pos = rng.uniform(0, np.sqrt(N * 0.8), (N, 2))
    _, idx = cKDTree(pos).query(pos, C + 1)
    x, u, f = (ti.Vector.field(2, fp, N) for _ in range(3))
    w, m, r, tq = (ti.field(fp, N) for _ in range(4))
    xi = ti.field(fp, (N, C))
    nb = ti.field(ti.i32, (N, C))
    x.from_numpy(pos.astype(dtype))
    nb.from_numpy(idx[:, 1:].astype(np.int32))
    u.from_numpy(rng.normal(0, 0.01, (N, 2)).astype(dtype))
    w.fill(0.01)
    m.fill(0.8)
    r.fill(0.56)

    @ti.kernel
    def step(dt: fp):
        for i in range(N):
            fi = ti.Vector([0.0, 0.0])
            t = 0.0
            for k in range(C):
                j = nb[i, k]
                dr = x[i] - x[j]
                d2 = dr.norm_sqr()
                touch = r[i] + r[j]
                if d2 < touch * touch * 1.5:
                    inv = 1.0 / ti.sqrt(d2)
                    n = dr * inv
                    tv = ti.Vector([-n[1], n[0]])
                    du = u[i] - u[j]
                    vt = du.dot(tv) - (w[i] * r[i] + w[j] * r[j])
                    damping = 0.6 * ti.sqrt(1e4 * m[i] * m[j] / (m[i] + m[j]))
                    fn = ti.max(1e4 * (touch - d2 * inv) - damping * du.dot(n), 0.0)
                    z = xi[i, k] + vt * dt
                    ft = -5e3 * z
                    if ti.abs(ft) > 0.4 * fn:
                        z = ti.math.sign(z) * 0.4 * fn / 5e3
                        ft = -5e3 * z
                    xi[i, k] = z
                    fi += fn * n + ft * tv
                    t -= r[i] * ft
            f[i] = fi
            tq[i] = t

    step(1e-4)
    best = np.inf
    for _ in range(7):
        t0 = time.perf_counter()
        for _ in range(200):
            step(1e-4)
        ti.sync()
        best = min(best, time.perf_counter() - t0)
    print(f"float{bits}: {best / 200 / N * 1e9:.1f} ns a grain-step")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bits", nargs="?", default="64", choices=("32", "64"), help="float width")
    main(p.parse_args().bits)
