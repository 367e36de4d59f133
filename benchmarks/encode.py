"""Descriptor and patch-extraction throughput on this machine's CPU.

    python3 benchmarks/encode.py [--patches 4500] [--repeats 5] [--threads 2] [--no-compile]

Prints the machine, the GFLOP/s of a large float32 matmul (the ceiling), the CAE-128
encoder throughput (patches/s) and achieved GFLOP/s for eager NCHW, channels-last
and torch.compile at several batch sizes, ONNX Runtime in float32 and int8 (dynamic and static
quantisation; only when ``onnxruntime`` and ``onnx`` are installed, they are not dependencies),
wider CAE variants, the AE and PCA baselines, and the time to cut the patches of a 640x480 frame
at step 8.
Inputs are random (throughput does not depend on the values). Times are the best
of ``--repeats`` runs; the load average is printed because other processes skew them.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._timing import best_time  # noqa: E402
from codebook.descriptors import load_descriptor, make_descriptor  # noqa: E402
from codebook.patches import extract_patches, grid_centres  # noqa: E402


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def matmul_gflops(repeats: int, n: int = 2048) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    return 2 * n ** 3 / best_time(lambda: a @ b, repeats) / 1e9


def encode_rate(model, x: np.ndarray, batch: int, repeats: int) -> float:
    return len(x) / best_time(lambda: model.encode(x, batch_size=batch), repeats)


def compiled_rate(model, x: np.ndarray, batch: int, repeats: int) -> tuple[float, float]:
    """(patches/s, max |compiled - eager|) of torch.compile(model.features)."""
    fn = torch.compile(model.features, dynamic=False)
    xt = torch.from_numpy(x)

    xt = xt[: len(xt) // batch * batch]  # whole batches: one static shape, one compilation

    def run():
        with torch.inference_mode():
            return torch.cat([fn(xt[i:i + batch]) for i in range(0, len(xt), batch)])

    with torch.inference_mode():
        diff = float((run() - model.features(xt)).abs().max())
    return len(xt) / best_time(run, repeats), diff


def onnx_rates(model, x: np.ndarray, batch: int, repeats: int, threads: int, folder: Path) -> list:
    """[(variant, patches/s, max |feature - eager feature|)] for ONNX Runtime float32, dynamic int8
    and static int8 (QDQ, calibrated on 512 of the patches; with the benchmark's random patches the
    int8 errors are errors on noise, a rough guide only). Raises ImportError without
    onnxruntime / onnx."""
    import onnxruntime as ort
    from onnxruntime.quantization import (CalibrationDataReader, QuantFormat, QuantType, quantize_dynamic,
                                          quantize_static)

    class Encoder(torch.nn.Module):
        def __init__(self, m):
            super().__init__()
            self.m = m

        def forward(self, t):
            return self.m.features(t)

    class Calibration(CalibrationDataReader):
        def __init__(self):
            self.batches = iter([{"x": x[i:i + 128]} for i in range(0, 512, 128)])

        def get_next(self):
            return next(self.batches, None)

    folder.mkdir(parents=True, exist_ok=True)
    fp32, dyn, sta = folder / "cae.onnx", folder / "cae_int8_dynamic.onnx", folder / "cae_int8_static.onnx"
    model.channels_last = False
    torch.onnx.export(Encoder(model), (torch.from_numpy(x[:2]),), str(fp32), dynamo=False, opset_version=17,
                      input_names=["x"], output_names=["f"], dynamic_axes={"x": {0: "n"}, "f": {0: "n"}})
    quantize_dynamic(str(fp32), str(dyn), weight_type=QuantType.QInt8)
    quantize_static(str(fp32), str(sta), Calibration(), quant_format=QuantFormat.QDQ,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
    ref = model.encode(x, batch_size=batch)
    rows = []
    for name, path in (("onnxruntime float32", fp32), ("onnxruntime int8 dynamic", dyn),
                       ("onnxruntime int8 static", sta)):
        so = ort.SessionOptions()
        so.intra_op_num_threads, so.inter_op_num_threads = threads, 1
        sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])

        def run():
            return np.concatenate([sess.run(None, {"x": x[i:i + batch]})[0] for i in range(0, len(x), batch)])

        rows.append((name, len(x) / best_time(run, repeats), float(np.abs(run() - ref).max())))
    return rows


def synthetic_frame(h: int = 480, w: int = 640):
    """A tilted textured plane at ~600 mm with 5% depth holes: rgb uint8, depth mm, K."""
    K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(0)
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    depth = (600.0 + 0.3 * (u - w / 2) + 0.1 * (v - h / 2)).astype(np.float32)
    depth[rng.random((h, w)) < 0.05] = 0.0
    rgb = (127 + 100 * np.stack([np.sin(u / 17.0), np.cos(v / 23.0), np.sin((u + v) / 31.0)], -1)).astype(np.uint8)
    return rgb, depth, K


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--patches", type=int, default=4500)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-compile", action="store_true", help="skip torch.compile")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    x = np.random.default_rng(0).uniform(-1, 1, (args.patches, 4, 32, 32)).astype(np.float32)

    print(f"machine : {cpu_model()}; {os.cpu_count()} logical CPUs, "
          f"{len(os.sched_getaffinity(0))} usable; torch {torch.__version__} "
          f"({torch.get_num_threads()} threads); python {platform.python_version()}")
    print(f"load    : {' '.join(f'{l:.2f}' for l in os.getloadavg())} (1/5/15 min)")
    peak = matmul_gflops(args.repeats)
    print(f"matmul  : 2048x2048 float32: {peak:.1f} GFLOP/s")

    print("\n-- patch extraction: 640x480 frame, grid step 8 --")
    rgb, depth, K = synthetic_frame()
    centres = grid_centres(depth, step=8)
    out = {}
    t = best_time(lambda: out.update(r=extract_patches(rgb, depth, K, centres)), args.repeats)
    n = len(out["r"][1])
    print(f"extract : {n} patches (of {len(centres)} centres) in {t * 1e3:.1f} ms "
          f"({n / t:,.0f} patches/s)")

    print(f"\n-- CAE-128 encoder (the shipped weights), {args.patches} random patches --")
    cae = load_descriptor().eval()
    macs = cae.encoder_macs()
    print(f"widths {list(cae.widths)}, features {cae.feature_activation}: {macs / 1e6:.3f} M MAC = "
          f"{2 * macs / 1e6:.3f} MFLOP per patch")
    print(f"{'variant':<28}{'batch':>7}{'patches/s':>12}{'GFLOP/s':>9}{'% matmul':>10}")
    rows = []
    for layout in ("eager NCHW", "channels-last"):
        cae.channels_last = layout == "channels-last"
        for batch in (128, 256, 512, 1024, args.patches):
            r = encode_rate(cae, x, batch, args.repeats)
            rows.append((layout, batch, r))
            g = r * 2 * macs / 1e9
            print(f"{layout:<28}{batch:>7}{r:>12,.0f}{g:>9.1f}{100 * g / peak:>9.1f}%")
    if not args.no_compile:
        for layout in ("compiled NCHW", "compiled channels-last"):
            cae.channels_last = layout.endswith("channels-last")
            try:
                t0 = time.perf_counter()
                r, diff = compiled_rate(cae, x, 256, args.repeats)
                g = r * 2 * macs / 1e9
                print(f"{layout:<28}{256:>7}{r:>12,.0f}{g:>9.1f}{100 * g / peak:>9.1f}%"
                      f"   (compile+bench {time.perf_counter() - t0:.0f} s, max |diff| {diff:.1e})")
            except Exception as e:  # inductor needs a C++ toolchain; report, do not fail
                print(f"{layout:<28} torch.compile failed: {type(e).__name__}: {str(e).splitlines()[0][:120]}")
    try:
        for name, r, diff in onnx_rates(cae, x, 256, args.repeats, args.threads,
                                        Path(__file__).resolve().parent / "out" / "onnx"):
            g = r * 2 * macs / 1e9
            print(f"{name:<28}{256:>7}{r:>12,.0f}{g:>9.1f}{100 * g / peak:>9.1f}%   (max |diff| {diff:.1e})")
    except ImportError as e:
        print(f"onnxruntime: skipped ({e}; pip install onnxruntime onnx to time it)")
    except Exception as e:  # export or quantisation failed: report, do not lose the other figures
        print(f"onnxruntime: failed: {type(e).__name__}: {str(e).splitlines()[0][:120]}")
    cae.channels_last = True
    best = max(rows, key=lambda r: r[2])
    print(f"best eager: {best[0]}, batch {best[1]}: {best[2]:,.0f} patches/s "
          f"({'meets' if best[2] >= 20000 else 'MISSES'} the 20,000 patches/s target)")

    print("\n-- wider CAE-128 variants (channels-last, batch 256 / 512) --")
    for widths in ((8, 16, 16), (8, 16, 32), (16, 32, 32), (16, 32, 64), (32, 64, 64)):
        m = make_descriptor("cae", 128, widths=widths, feature_activation="tanh").eval()
        mm = m.encoder_macs()
        r = max(encode_rate(m, x, b, args.repeats) for b in (256, 512))
        print(f"widths {str(list(widths)):<14}{mm / 1e6:>7.3f} M MAC{r:>12,.0f} patches/s"
              f"{r * 2 * mm / 1e9:>8.1f} GFLOP/s")

    print("\n-- baselines, F = 128 (batch 512) --")
    pca = make_descriptor("pca", 128)
    pca.fit(x[:1000])
    for name, m in (("AE-128 (hidden 1024)", make_descriptor("ae", 128).eval()), ("PCA-128", pca)):
        mm = m.encoder_macs()
        r = encode_rate(m, x, 512, args.repeats)
        print(f"{name:<22}{mm / 1e6:>7.3f} M MAC{r:>12,.0f} patches/s{r * 2 * mm / 1e9:>8.1f} GFLOP/s")


if __name__ == "__main__":
    main()
