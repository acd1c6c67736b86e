"""Size of the bundled grid values (docs/grid_dp.md, "Bundled values"): for each variant of the
cached default solve, 1e-3 codes differenced along the last axis and LZMA-compressed; checks
that decoding gives the codes back. Run: python docs/sweeps/bundle_size.py"""

import json
import lzma
import time

import numpy as np

import games
from learned_values.grid.io import default_solution_path

QUANTUM = 1e-3


def main():
    path = default_solution_path(games.scenario("crossing-5d"))
    data = np.load(path)
    total = 0
    for name in json.loads(str(data["metadata"]))["variants"]:
        v = data[f"values/{name}"].astype(np.float64)
        codes = np.floor((v - v.min()) / QUANTUM).astype(np.int32)
        deltas = np.diff(codes, axis=-1, prepend=0).astype(np.int16)
        start = time.time()
        blob = lzma.compress(deltas.tobytes(), preset=6)
        t_compress = time.time() - start
        start = time.time()
        back = np.frombuffer(lzma.decompress(blob), np.int16).reshape(codes.shape)
        assert np.array_equal(np.cumsum(back.astype(np.int32), axis=-1), codes)
        t_decode = time.time() - start
        total += len(blob)
        print(f"{name:22} {len(blob) / 1e6:.2f} MB, compress {t_compress:.0f} s, "
              f"decode {t_decode:.2f} s", flush=True)
    print(f"total {total / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
