#!/usr/bin/env python3
"""Convert the Stanford bunny from the npm package `bunny` to assets/models/bunny.obj.

Usage (run once; the OBJ is committed):
    cd /tmp && npm pack bunny && tar xzf bunny-*.tgz
    python3 scripts/bunny-to-obj.py /tmp/package/index.js assets/models/bunny.obj

The package's index.js is `exports.positions=[[x,y,z],...];exports.cells=[[a,b,c],...]`
(1839 vertices, 3674 triangles, closed). The bunny is about 9.7 units tall in those units;
it is scaled by 0.1 to metres (0.97 m tall, about 1 m along its longest side) and moved so
that its bounding box is centred on the origin, y up as in the source. Faces are flipped if
needed so that they are counter-clockwise seen from outside.
"""
import json
import re
import sys

SCALE = 0.1

def main(src, dst):
    text = open(src, encoding="utf-8").read()
    pos = json.loads(re.search(r"exports\.positions\s*=\s*(\[.*?\]\])", text, re.S).group(1))
    cells = json.loads(re.search(r"exports\.cells\s*=\s*(\[.*?\]\])", text, re.S).group(1))
    lo = [min(p[a] for p in pos) for a in range(3)]
    hi = [max(p[a] for p in pos) for a in range(3)]
    centre = [0.5 * (lo[a] + hi[a]) for a in range(3)]
    pts = [[(p[a] - centre[a]) * SCALE for a in range(3)] for p in pos]
    vol = 0.0
    for a, b, c in cells:
        pa, pb, pc = pts[a], pts[b], pts[c]
        vol += (pa[0] * (pb[1] * pc[2] - pb[2] * pc[1])
                - pa[1] * (pb[0] * pc[2] - pb[2] * pc[0])
                + pa[2] * (pb[0] * pc[1] - pb[1] * pc[0])) / 6.0
    if vol < 0:
        cells = [[a, c, b] for a, b, c in cells]
    ext = [(hi[a] - lo[a]) * SCALE for a in range(3)]
    with open(dst, "w", encoding="utf-8", newline="\n") as f:
        f.write("# The Stanford bunny.\n")
        f.write("# Source: Stanford University Computer Graphics Laboratory, Stanford 3D Scanning\n")
        f.write("# Repository (http://graphics.stanford.edu/data/3Dscanrep/), via the npm package\n")
        f.write("# `bunny` 1.0.1 by Mikola Lysenko (licence: Public Domain, as stated by the package).\n")
        f.write("# Stanford asks that the source of the model be acknowledged.\n")
        f.write("# Converted by scripts/bunny-to-obj.py: scaled by %g to metres, bounding box\n" % SCALE)
        f.write("# centred on the origin, y up; %d vertices, %d triangles; extent %.4f x %.4f x %.4f m.\n"
                % (len(pts), len(cells), ext[0], ext[1], ext[2]))
        for p in pts:
            f.write("v %.7f %.7f %.7f\n" % tuple(p))
        for a, b, c in cells:
            f.write("f %d %d %d\n" % (a + 1, b + 1, c + 1))
    print("wrote %s: %d vertices, %d triangles, volume %.5f m^3 (flipped: %s)"
          % (dst, len(pts), len(cells), abs(vol), vol < 0))

if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
