"""Reads an Undriven checkpoint file (engine/checkpoint/checkpoint.h) with
numpy only: (config, tensors) of its policy, for the peer comparisons
(torch_compare.py, onnx_compare.py)."""
import struct

import numpy as np


def read_checkpoint(path):
    b = open(path, "rb").read()
    assert b[:8] == b"UNDRVCKP", "not an Undriven checkpoint"
    version, size, _crc = struct.unpack_from("<IQI", b, 8)
    assert version == 1 and len(b) == 24 + size
    p = 24

    def u8():
        nonlocal p
        p += 1
        return b[p - 1]

    def u32():
        nonlocal p
        p += 4
        return struct.unpack_from("<I", b, p - 4)[0]

    def u64():
        nonlocal p
        p += 8
        return struct.unpack_from("<Q", b, p - 8)[0]

    def f64():
        nonlocal p
        p += 8
        return struct.unpack_from("<d", b, p - 8)[0]

    def s():
        nonlocal p
        n = u32()
        p += n
        return b[p - n:p].decode()

    def f32a():
        nonlocal p
        n = u64()
        a = np.frombuffer(b, dtype="<f4", count=n, offset=p)
        p += 4 * n
        return a

    s()  # model type
    config = {s(): s() for _ in range(u32())}
    u8(), f64()
    [s() for _ in range(u32())]
    s(), s()
    f32a(), f32a()
    [u8() for _ in range(u32())]
    tensors = {}
    for _ in range(u32()):
        name = s()
        rows, cols = u32(), u32()
        tensors[name] = f32a().reshape(cols, rows).T.copy()  # column-major
    return config, tensors
