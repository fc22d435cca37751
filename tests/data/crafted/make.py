#!/usr/bin/env python3
"""Writes the crafted files of tests/data/crafted (issue 14): each made a reader panic, abort
or mislead before it was hardened; tests/cli.rs (`crafted`) reads every one.

    python3 make.py CLEAN.mcap

CLEAN.mcap is a clean 1 s dataset: `aidnav simulate auv-survey -o c2 --duration-s 1`."""
import struct
import sys


def elem(ty, data):
    pad = (-len(data)) % 8
    return struct.pack('<II', ty, len(data)) + data + b'\0' * pad


def matrix(name, cls, dims, body):
    flags = elem(6, struct.pack('<II', cls, 0))
    d = elem(5, b''.join(struct.pack('<i', x) for x in dims))
    n = elem(1, name.encode())
    return elem(14, flags + d + n + body)


def double(name, dims, values):
    return matrix(name, 6, dims, elem(9, b''.join(struct.pack('<d', v) for v in values)))


def struct_(name, fields):
    ln = 32
    fn = b''.join(f[0].encode().ljust(ln, b'\0') for f in fields)
    body = struct.pack('<HHI', 5, 4, ln) + elem(1, fn)
    for _, (dims, values) in fields:
        body += double('', dims, values)
    return matrix(name, 2, [1, 1], body)


def mat(var):
    head = b'MATLAB 5.0 MAT-file, crafted for aidnav issue 14'.ljust(116, b' ')
    return head + b'\0' * 8 + struct.pack('<H', 0x0100) + b'IM' + var


def noise():
    return [(n, ([1, 3], [1e-3] * 3)) for n in
            ['arw', 'vrw', 'gb_sta', 'ab_sta', 'gb_dyn', 'ab_dyn', 'gb_corr', 'ab_corr']]


t = [0.0, 0.005, 0.01, 0.015, 0.02]
fb = [0.0] * 5 + [0.0] * 5 + [-9.8] * 5
wb = [0.0] * 15
# fb claims 5x3 but holds 6 values: the NaveGo importer indexed past the data (exit 101).
open('imu-dims-disagree.mat', 'wb').write(mat(struct_('imu', [
    ('t', ([5, 1], t)), ('fb', ([5, 3], fb[:6])), ('wb', ([5, 3], wb))] + noise())))
# t empty: the importer indexed t[0] of nothing.
open('imu-empty-t.mat', 'wb').write(mat(struct_('imu', [
    ('t', ([0, 1], [])), ('fb', ([0, 3], [])), ('wb', ([0, 3], []))] + noise())))
# Gyro rates in deg/s where NaveGo has rad/s.
open('imu-rates-in-degrees.mat', 'wb').write(mat(struct_('imu', [
    ('t', ([5, 1], t)), ('fb', ([5, 3], fb)), ('wb', ([5, 3], [90.0] * 15))] + noise())))
# GNSS latitude and longitude in degrees where NaveGo has radians.
open('gnss-lat-in-degrees.mat', 'wb').write(mat(struct_('gnss', [
    ('t', ([3, 1], [0.0, 1.0, 2.0])), ('lat', ([3, 1], [51.0] * 3)),
    ('lon', ([3, 1], [-114.0] * 3)), ('h', ([3, 1], [1100.0] * 3)),
    ('vel', ([3, 3], [0.0] * 9)), ('larm', ([3, 1], [0.0] * 3)), ('stdm', ([1, 3], [5.0] * 3))])))

if len(sys.argv) > 1:
    clean = bytearray(open(sys.argv[1], 'rb').read())
    i, chunk = 8, None
    while i + 9 <= len(clean):
        op, ln = clean[i], struct.unpack_from('<Q', clean, i + 1)[0]
        if op == 6 and chunk is None:
            chunk = i
        i += 9 + ln
    body = chunk + 9
    cl = struct.unpack_from('<I', clean, body + 28)[0]
    size_at = body + 32 + cl  # the chunk's compressed_size

    def save(name, b):
        open(name, 'wb').write(bytes(b))
    save('clean.mcap', clean)
    # compressed_size with its top bit set: a `capacity overflow` panic before.
    b = bytearray(clean)
    b[size_at + 7] ^= 0x80
    save('chunk-size-flip.mcap', b)
    # The chunk record's length 70002704996218: the 70 TB allocation abort (exit 134) before.
    b = bytearray(clean)
    struct.pack_into('<Q', b, chunk + 1, 70002704996218)
    save('record-length-70tb.mcap', b)
    # One bit of the compressed records: different numbers without a word before.
    b = bytearray(clean)
    b[size_at + 8 + 200] ^= 0x04
    save('chunk-data-flip.mcap', b)
