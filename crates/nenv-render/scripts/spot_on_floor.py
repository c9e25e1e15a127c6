#!/usr/bin/env python3
"""Writes the parity mesh: Spot scaled by 1.6 and standing on y = 0, as the Mitsuba harness's
parity/make_mesh.py writes it (mitsuba_parity.sh and paper_protocol.sh use it).

usage: spot_on_floor.py SPOT.obj OUT.obj"""
import sys

src = open(sys.argv[1]).read().splitlines()
ymin = min(float(line.split()[2]) for line in src if line.startswith('v '))
out = []
for line in src:
    if line.startswith('v '):
        x, y, z = map(float, line.split()[1:4])
        out.append(f'v {x * 1.6:.6f} {(y - ymin) * 1.6:.6f} {z * 1.6:.6f}')
    elif line.startswith(('vn ', 'vt ', 'f ')):
        out.append(line)
open(sys.argv[2], 'w').write('\n'.join(out) + '\n')
