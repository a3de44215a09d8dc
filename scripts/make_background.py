#!/usr/bin/env python3
"""Writes backgrounds/lab.png: a plain synthetic 640x480 "lab" behind the arm (a wall with a
gradient and panel lines, a floor, a shelf), so the default scene needs no camera. Standard
library only; run from the repository root."""
import struct
import zlib

W, H = 640, 480


def pixel(x, y):
    if y < 300:  # wall
        g = 175 + int(25 * (1 - y / 300))
        r, gg, b = g - 8, g - 2, g + 6
        if x % 160 in (0, 1) or y in (120, 121):
            r, gg, b = r - 25, gg - 25, b - 25
        if 60 <= y < 72 and 420 <= x < 600:  # shelf
            r, gg, b = 120, 95, 70
        if 20 <= y < 60 and 440 <= x < 470:  # a box on it
            r, gg, b = 60, 90, 140
    else:  # floor
        f = 120 - int(30 * (y - 300) / 180)
        r, gg, b = f + 10, f + 5, f
        if (x + (y - 300) * 2) % 80 < 2:
            r, gg, b = r - 15, gg - 15, b - 15
    return bytes((max(0, min(255, r)), max(0, min(255, gg)), max(0, min(255, b))))


rows = b"".join(b"\x00" + b"".join(pixel(x, y) for x in range(W)) for y in range(H))


def chunk(kind, data):
    c = kind + data
    return struct.pack(">I", len(data)) + c + struct.pack(">I", zlib.crc32(c) & 0xFFFFFFFF)


png = b"\x89PNG\r\n\x1a\n"
png += chunk(b"IHDR", struct.pack(">IIBBBBB", W, H, 8, 2, 0, 0, 0))
png += chunk(b"IDAT", zlib.compress(rows, 9))
png += chunk(b"IEND", b"")
with open("backgrounds/lab.png", "wb") as f:
    f.write(png)
