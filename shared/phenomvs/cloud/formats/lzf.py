"""LZF decompression (liblzf's format), for PCD's ``binary_compressed`` data.

Pure Python, one loop turn a token: a literal run or a back-reference is copied as one slice.
"""

from __future__ import annotations


def lzf_decompress(data: bytes, expected: int) -> bytes:
    """Decompress an LZF block (liblzf's format, as PCL's binary_compressed uses).

    A control byte below 32 is followed by that many plus one literal bytes;
    otherwise its top three bits are a length (7 means: add the next byte),
    its low five bits and the next byte a backwards distance, and length + 2
    bytes are copied from distance + 1 bytes back (the copy may overlap what
    it writes, which repeats a pattern). Raises ValueError on corrupt input.
    """
    out = bytearray()
    i, n, size = 0, len(data), 0  # `size` tracks len(out): one Python loop turn per token, kept lean
    while i < n:
        ctrl = data[i]
        if ctrl < 32:
            end = i + ctrl + 2
            if end > n:
                raise ValueError(f"a literal run of {ctrl + 1} bytes passes the end of the data")
            out += data[i + 1:end]
            size += ctrl + 1
            i = end
            continue
        length = ctrl >> 5
        if length == 7:
            if i + 1 >= n:
                raise ValueError("the data ends inside a back-reference")
            length += data[i + 1]
            i += 1
        if i + 1 >= n:
            raise ValueError("the data ends inside a back-reference")
        distance = ((ctrl & 0x1F) << 8) + data[i + 1] + 1
        i += 2
        length += 2
        ref = size - distance
        if ref < 0:
            raise ValueError(f"a back-reference points {distance} bytes back, before the start of the output")
        if distance >= length:
            out += out[ref:ref + length]
        else:  # an overlapping copy repeats the last `distance` bytes
            out += (out[ref:size] * (length // distance + 1))[:length]
        size += length
        if size > expected:
            raise ValueError(f"unpacks to more than the {expected} bytes the header announces")
    if size > expected:
        raise ValueError(f"unpacks to more than the {expected} bytes the header announces")
    return bytes(out)
