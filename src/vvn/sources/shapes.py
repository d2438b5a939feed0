"""The procedural classes' shapes: one builder per class (car, chair, aeroplane, sofa, tvmonitor).

Each builder draws its parameters from the generator it is given and returns ``(parts, keypoints,
texture layers)``: the :class:`~vvn.sources.meshparts.MeshParts` of the model in its build frame
(z up, front towards -y, right side at +x), the keypoints of its right side and its symmetry plane
(build frame; :func:`vvn.sources.procedural.make_model` mirrors the ``right*`` ones), and the
texture layers (:mod:`vvn.sources.texture`).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .meshparts import (
    MeshParts,
    box_mesh,
    hull_mesh,
    loft,
    prism_yz,
    ring_x,
    ring_y,
    ring_z,
    section_x,
    section_y,
    superellipse_z,
    tube_mesh,
)
from .texture import hsv_color, pattern_layers, random_color, vary_color

__all__ = ["BUILDERS"]

#: keypoints sit this far (build units, ~0.3 % of the diagonal) inside the part they mark, so that a
#: keypoint on a face seen edge-on is not decided by grazing rays
_IN = 0.003


def _car(rng: np.random.Generator):
    P = MeshParts()
    style = ("sedan", "hatchback", "suv", "coupe")[int(rng.choice(4, p=[0.35, 0.25, 0.25, 0.15]))]
    L = rng.uniform(0.82, 0.95)
    W = rng.uniform(0.15, 0.19)
    r = rng.uniform(0.058, 0.078) * (1.12 if style == "suv" else 1.0)
    tw = rng.uniform(0.035, 0.055)
    zb = r * (rng.uniform(0.75, 0.95) if style == "suv" else rng.uniform(0.5, 0.7))
    body_h = rng.uniform(0.14, 0.18) if style == "suv" else rng.uniform(0.10, 0.135)
    belt = zb + body_h
    cabin_h = {"sedan": (0.085, 0.11), "hatchback": (0.09, 0.12), "suv": (0.10, 0.13), "coupe": (0.065, 0.085)}[style]
    roof = belt + rng.uniform(*cabin_h)
    hood_len = L * (rng.uniform(0.16, 0.24) if style in ("suv", "hatchback") else rng.uniform(0.24, 0.32))
    ws_run = L * rng.uniform(0.09, 0.16) * (1.3 if style == "coupe" else 1.0)
    roof_len = L * (rng.uniform(0.34, 0.46) if style in ("suv", "hatchback") else rng.uniform(0.24, 0.34))
    y_ws = -L / 2 + hood_len
    y_rf = y_ws + ws_run
    y_rr = min(y_rf + roof_len, L / 2 - 0.06)
    if style in ("hatchback", "suv"):
        y_rw = L / 2 - rng.uniform(0.02, 0.05)
        y_rw = max(y_rw, y_rr + 0.02)
    else:
        y_rw = min(y_rr + L * rng.uniform(0.08, 0.14) * (1.4 if style == "coupe" else 1.0), L / 2 - 0.09)
    hood_front = belt - rng.uniform(0.01, 0.035)
    trunk_h = belt - rng.uniform(0.0, 0.015)
    pexp = rng.uniform(3.5, 6.0)  # squareness of the body sections
    body_color = hsv_color(rng.random(), rng.uniform(0.0, 0.85), rng.uniform(0.35, 0.95))
    if rng.random() < 0.25:  # white / silver / black cars
        body_color = np.full(3, rng.choice([0.92, 0.75, 0.55, 0.2]))
    body_color = vary_color(rng, body_color, 0.03)
    glass = vary_color(rng, (0.12, 0.15, 0.2), 0.05)
    dark = vary_color(rng, (0.1, 0.1, 0.1), 0.04)

    # lower body: loft of superellipse sections along y (front at -y)
    d = 0.03
    stations = [  # (y, z_bottom, z_top, half-width)
        (-L / 2, zb + 0.025, hood_front - 0.03, W * 0.9),
        (-L / 2 + d, zb, hood_front, W),
        (y_ws, zb, belt, W),
        (min(y_rw, L / 2 - 2 * d), zb, belt, W),
        (L / 2 - d, zb, trunk_h, W),
        (L / 2, zb + 0.025, trunk_h - 0.03, W * 0.9),
    ]
    rings = [section_y(y, 0.5 * (b + t), w, 0.5 * (t - b), pexp, 24) for y, b, t, w in stations]
    P.add(loft(np.stack(rings)), body_color)

    # cabin: convex hull; roof faces in body colour, the rest glass
    wb, wt = W * 0.93, W * rng.uniform(0.72, 0.85)
    base = [(wb, y_ws, belt - 0.01), (wb, y_rw, belt - 0.01)]
    top = [(wt, y_rf, roof), (wt, y_rr, roof)]
    pts = np.array([(s * x, y, z) for x, y, z in base + top for s in (1.0, -1.0)])
    V, F = hull_mesh(pts)
    tri = V[F]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nz = nrm[:, 2] / np.linalg.norm(nrm, axis=1)
    P.add((V, F), np.where((nz > 0.97)[:, None], body_color, glass))
    # pillars along the cabin edges and a B pillar, in body colour
    pr = 0.008
    ym = 0.5 * (y_rf + y_rr)
    yb = 0.5 * (y_ws + y_rw)
    for (x0, y0, z0), (x1, y1, z1) in [
        ((wb, y_ws, belt), (wt, y_rf, roof)),
        ((wb, y_rw, belt), (wt, y_rr, roof)),
        ((wb, yb, belt), (wt, ym, roof)),  # B pillar
    ]:
        P.add(tube_mesh((x0, y0, z0), (x1, y1, z1), pr, n=6), body_color, mirrored=True)

    # wheels: tyre loft + hub disc, right side built, left mirrored
    y_f = -L / 2 + rng.uniform(0.17, 0.23) * L
    y_b = L / 2 - rng.uniform(0.17, 0.24) * L
    x_out = W + 0.012
    x_in = x_out - tw
    hub_color = vary_color(rng, np.full(3, rng.uniform(0.45, 0.85)), 0.05)
    for yw in (y_f, y_b):
        tyre = np.stack([ring_x(x_in, yw, r, r * 0.9), ring_x(x_in + 0.008, yw, r, r),
                         ring_x(x_out - 0.008, yw, r, r), ring_x(x_out, yw, r, r * 0.9)])
        P.add(loft(tyre), dark, mirrored=True)
        hub = np.stack([ring_x(x_out - 0.01, yw, r, r * 0.6, 12), ring_x(x_out + 0.004, yw, r, r * 0.6, 12)])
        P.add(loft(hub), hub_color, mirrored=True)

    # lights, grille, bumpers, mirrors
    nose_b, nose_t = stations[0][1], stations[0][2]
    zl = nose_t - 0.35 * (nose_t - nose_b)
    lh = min(0.012, 0.25 * (nose_t - nose_b))
    xl = 0.62 * W
    lw = rng.uniform(0.12, 0.18) * W
    light_color = vary_color(rng, (0.95, 0.93, 0.75), 0.04)
    P.add(box_mesh((xl - lw, -L / 2 - 0.005, zl - lh), (xl + lw, -L / 2 + 0.02, zl + lh)), light_color, mirrored=True)
    tail_b, tail_t = stations[-1][1], stations[-1][2]
    zt = tail_t - 0.35 * (tail_t - tail_b)
    th_ = min(0.012, 0.25 * (tail_t - tail_b))
    xt = 0.66 * W
    tail_color = vary_color(rng, (0.75, 0.08, 0.08), 0.06)
    P.add(box_mesh((xt - lw, L / 2 - 0.02, zt - th_), (xt + lw, L / 2 + 0.005, zt + th_)), tail_color, mirrored=True)
    gw = xl - lw - 0.01
    P.add(box_mesh((-gw, -L / 2 - 0.003, zl - 1.6 * lh), (gw, -L / 2 + 0.02, zl + 0.6 * lh)), dark)
    bump_color = dark if rng.random() < 0.5 else body_color * 0.8
    bh = rng.uniform(0.02, 0.035)
    for y0, y1 in ((-L / 2 - 0.008, -L / 2 + 0.04), (L / 2 - 0.04, L / 2 + 0.008)):
        P.add(box_mesh((-0.95 * W, y0, zb), (0.95 * W, y1, zb + bh)), bump_color)
    P.add(box_mesh((W - 0.005, y_ws + 0.005, belt + 0.005), (W + 0.025, y_ws + 0.03, belt + 0.025)), body_color, mirrored=True)
    if style == "sedan" and rng.random() < 0.3:  # spoiler
        P.add(box_mesh((-0.8 * W, L / 2 - 0.06, trunk_h + 0.02), (0.8 * W, L / 2 - 0.02, trunk_h + 0.03)), body_color)
        P.add(box_mesh((0.55 * W, L / 2 - 0.05, trunk_h - 0.01), (0.6 * W, L / 2 - 0.03, trunk_h + 0.02)), body_color, mirrored=True)

    kp = {
        "right_front_wheel": (x_out + 0.002, y_f, r),
        "right_back_wheel": (x_out + 0.002, y_b, r),
        "right_front_light": (xl, -L / 2 - 0.002, zl),
        "right_back_light": (xt, L / 2 + 0.002, zt),
        "right_back_trunk": (0.62 * W, L / 2 - d,
                             0.5 * (zb + trunk_h) + superellipse_z(0.62 * W, W, 0.5 * (trunk_h - zb), pexp) - _IN),
        "upper_right_windshield": (wt - _IN, y_rf + _IN, roof - _IN),
        "upper_right_rearwindow": (wt - _IN, y_rr - _IN, roof - _IN),
    }
    # texture: body pattern below the belt line, a racing stripe or two-tone sometimes
    size = L
    layers = pattern_layers(rng, size, region=(np.array([0.0, -1, zb - 0.01]), np.array([W + 0.001, 1, belt + 0.002])))
    if rng.random() < 0.4:
        sw = rng.uniform(0.02, 0.05)
        layers.append(("solid", None, float(rng.uniform(0.4, 0.7)),
                       (np.array([0.0, -1, belt - 0.03]), np.array([sw, 1, roof + 1]))))
    return P, kp, layers


def _chair(rng: np.random.Generator):
    P = MeshParts()
    sw = rng.uniform(0.19, 0.26)  # seat half-width
    sd = rng.uniform(0.38, 0.50)  # seat depth
    hs = rng.uniform(0.40, 0.52)  # seat top above the floor
    st = rng.uniform(0.025, 0.07)  # seat thickness
    hb = rng.uniform(0.30, 0.52)  # back height above the seat
    tilt = math.radians(rng.uniform(0.0, 16.0))
    bt = rng.uniform(0.025, 0.05)  # back thickness
    lt = rng.uniform(0.022, 0.045)  # leg thickness
    round_legs = rng.random() < 0.4
    splay = math.radians(rng.uniform(0.0, 6.0))
    arms = rng.random() < 0.35
    style = ("solid", "rails", "slats", "gap")[int(rng.integers(0, 4))]
    bw = sw * rng.uniform(0.85, 1.0)  # back half-width
    pw = rng.uniform(0.03, 0.05)  # post width
    wood = rng.random() < 0.5
    if wood:
        frame_color = hsv_color(rng.uniform(0.05, 0.11), rng.uniform(0.45, 0.75), rng.uniform(0.3, 0.75))
    else:
        frame_color = random_color(rng, s=(0.0, 0.6), v=(0.2, 0.9))
    seat_color = frame_color if rng.random() < 0.4 else random_color(rng)
    back_color = seat_color if rng.random() < 0.7 else random_color(rng)

    # seat
    P.add(box_mesh((-sw, -sd / 2, hs - st), (sw, sd / 2, hs)), seat_color)
    # legs: right side built, left mirrored
    inset = rng.uniform(0.0, 0.02)
    xl = sw - lt / 2 - inset
    yl = sd / 2 - lt / 2 - inset
    leg_h = hs - st
    spread = leg_h * math.tan(splay)
    feet = {}
    for name, ys in (("lower", -1.0), ("upper", 1.0)):
        top = np.array([xl, ys * yl, hs - st + 0.002])
        foot = np.array([xl + spread, ys * (yl + spread), 0.0])
        P.add(tube_mesh(foot, top, lt / 2, n=10, square=not round_legs), frame_color, mirrored=True)
        feet[name] = foot
    if rng.random() < 0.4:  # stretchers between front and back legs
        zs = rng.uniform(0.12, 0.3) * leg_h
        f = zs / leg_h
        x_at = xl + spread * (1 - f)
        y_at = yl + spread * (1 - f)
        P.add(tube_mesh((x_at, -y_at, zs), (x_at, y_at, zs), lt * 0.35, n=8, square=not round_legs), frame_color, mirrored=True)

    # back: parallelogram slabs in the (y, z) plane, leaning back by ``tilt``
    y0 = sd / 2 - bt
    dy = hb * math.tan(tilt)
    z_top = hs + hb

    def back_slab(x0, x1, za, zb_, color, thick=bt, mirrored=False):
        ya = y0 + (za - hs) / hb * dy
        yb_ = y0 + (zb_ - hs) / hb * dy
        poly = [(ya, za), (ya + thick, za), (yb_ + thick, zb_), (yb_, zb_)]
        P.add(prism_yz(x0, x1, poly), color, mirrored=mirrored)

    if style == "solid":
        back_slab(-bw, bw, hs - 0.002, z_top, back_color)
    else:
        back_slab(bw - pw, bw, hs - 0.002, z_top, frame_color, mirrored=True)
        rail_h = rng.uniform(0.05, 0.12)
        if style == "gap":
            gap_lo = hs + hb * rng.uniform(0.3, 0.5)
            back_slab(-bw + 0.001, bw - 0.001, gap_lo, z_top, back_color, thick=bt * 0.9)
        else:
            back_slab(-bw + 0.001, bw - 0.001, z_top - rail_h, z_top, back_color if style == "rails" else frame_color)
        if style == "rails":
            for frac in rng.uniform(0.25, 0.6, int(rng.integers(1, 3))):
                zr = hs + hb * frac
                back_slab(-bw + 0.001, bw - 0.001, zr, zr + rail_h * 0.6, back_color, thick=bt * 0.7)
        elif style == "slats":
            k = int(rng.integers(1, 5))
            swd = rng.uniform(0.02, 0.04)
            for x in np.linspace(-(bw - pw), bw - pw, k + 2)[1:-1]:
                back_slab(x - swd / 2, x + swd / 2, hs - 0.002, z_top - rail_h * 0.5, frame_color, thick=bt * 0.7)

    kp = {
        "seat_lower_right": (sw - _IN, -sd / 2 + _IN, hs - _IN),
        "seat_upper_right": (sw - _IN, y0, hs - _IN),
        "leg_lower_right": tuple(feet["lower"] + [0.0, 0.0, _IN]),
        "leg_upper_right": tuple(feet["upper"] + [0.0, 0.0, _IN]),
        "back_upper_right": (bw - _IN, y0 + dy + bt / 2, z_top - _IN),
    }
    if arms:
        ha = rng.uniform(0.17, 0.26)
        aw = rng.uniform(0.035, 0.06)
        apt = rng.uniform(0.02, 0.035)
        xa = sw + aw / 2
        ya_f = -sd / 2 + rng.uniform(0.0, 0.06)
        ya_b = y0 + ha / hb * dy + bt
        za = hs + ha
        P.add(box_mesh((sw - 0.002, ya_f, za - apt), (sw + aw, ya_b, za)), frame_color if wood else seat_color, mirrored=True)
        for ys in (ya_f + 0.03, ya_b - 0.03):
            P.add(tube_mesh((xa, ys, hs - st), (xa, ys, za - apt + 0.002), aw * 0.3, n=8, square=not round_legs),
                  frame_color, mirrored=True)
        kp["right_handle_front"] = (xa, ya_f + _IN, za - _IN)
        kp["right_handle_back"] = (xa, ya_b - _IN, za - _IN)
    size = 2 * sw
    layers = pattern_layers(rng, size)
    return P, kp, layers


def _wing(x_span: float, root_le: float, root_chord: float, tip_chord: float, sweep: float,
          z_root: float, dihedral: float, thick: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right wing (x from 0 to x_span) as a convex hull of two airfoil-ish sections; also the tip centre (3,)."""
    tip_le = root_le + x_span * math.tan(sweep)
    z_tip = z_root + x_span * math.tan(dihedral)
    pts = []
    for x, le, c, z in ((0.0, root_le, root_chord, z_root), (x_span, tip_le, tip_chord, z_tip)):
        t = thick * c
        pts += [(x, le, z), (x, le + 0.3 * c, z + t / 2), (x, le + 0.3 * c, z - t / 2),
                (x, le + c, z + 0.05 * t), (x, le + c, z - 0.05 * t)]
    V, F = hull_mesh(np.array(pts))
    return V, F, np.array([x_span, tip_le + 0.45 * tip_chord, z_tip])


def _aeroplane(rng: np.random.Generator):
    P = MeshParts()
    Lf = rng.uniform(0.75, 1.0)
    rf = rng.uniform(0.035, 0.058)
    ez = rng.uniform(1.0, 1.15)
    ln = Lf * rng.uniform(0.09, 0.16)
    lt = Lf * rng.uniform(0.22, 0.32)
    up = rng.uniform(0.55, 0.9)
    e_end = rng.uniform(0.1, 0.2)
    n = 20
    ys, zcs, rs = [], [], []
    for t in (0.0, 0.06, 0.18, 0.4, 0.65, 0.85, 1.0):
        ys.append(-Lf / 2 + ln * t)
        rs.append(rf * max(math.sqrt(1 - (1 - t) ** 2), 0.08))
        zcs.append(-0.18 * rf * (1 - t) ** 2)
    y_t0 = Lf / 2 - lt
    for s in (0.0, 0.3, 0.6, 0.85, 1.0):
        ys.append(y_t0 + lt * s)
        r = rf * (1 - (1 - e_end) * s)
        rs.append(r)
        zcs.append((rf - r) * up * ez)
    ys, zcs, rs = np.array(ys), np.array(zcs), np.array(rs)
    fus_color = vary_color(rng, np.full(3, rng.uniform(0.8, 0.97)), 0.03) if rng.random() < 0.6 else random_color(rng)
    rings = [section_y(y, zc, r, r * ez, 2.0, n) for y, zc, r in zip(ys, zcs, rs)]
    P.add(loft(np.stack(rings)), fus_color)

    def top_z(y):
        return float(np.interp(y, ys, zcs + rs * ez))

    def centre_z(y):
        return float(np.interp(y, ys, zcs))

    # wings
    S = rng.uniform(0.36, 0.55)
    cr = rng.uniform(0.14, 0.26)
    ct = cr * rng.uniform(0.25, 0.6)
    sweep = math.radians(rng.uniform(0.0, 35.0))
    dihedral = math.radians(rng.uniform(-2.0, 7.0))
    zw = rf * ez * (-0.55, 0.0, 0.55)[int(rng.choice(3, p=[0.55, 0.15, 0.3]))]
    y_w = -Lf / 2 + Lf * rng.uniform(0.33, 0.46)
    wing_color = fus_color if rng.random() < 0.5 else vary_color(rng, np.full(3, rng.uniform(0.55, 0.85)), 0.03)
    wV, wF, tip = _wing(S, y_w, cr, ct, sweep, zw, dihedral, 0.12)
    P.add((wV, wF), wing_color, mirrored=True)
    # engines under the wings
    n_eng = int(rng.choice(3, p=[0.25, 0.5, 0.25]))
    eng_color = vary_color(rng, np.full(3, rng.uniform(0.3, 0.8)), 0.04) if rng.random() < 0.6 else fus_color
    re = rng.uniform(0.022, 0.035)
    le_ = rng.uniform(0.10, 0.16)
    for k in range(n_eng):
        xe = S * (rng.uniform(0.28, 0.38) if k == 0 else rng.uniform(0.55, 0.68))
        y_le = y_w + xe * math.tan(sweep)
        z_wing = zw + xe * math.tan(dihedral) - 0.06 * cr
        ze = z_wing - re - 0.01
        ye0 = y_le - 0.45 * le_
        rings = [ring_y(xe, ye0, ze, re * 0.9), ring_y(xe, ye0 + 0.15 * le_, ze, re),
                 ring_y(xe, ye0 + le_, ze, re * 0.7)]
        P.add(loft(np.stack(rings)), eng_color, mirrored=True)
        P.add(box_mesh((xe - 0.004, y_le, ze), (xe + 0.004, y_le + 0.4 * le_, z_wing + 0.01)), eng_color, mirrored=True)
    # vertical fin
    tail_color = random_color(rng, s=(0.5, 1.0), v=(0.4, 0.95)) if rng.random() < 0.75 else fus_color
    hf = rng.uniform(0.11, 0.2)
    cf = rng.uniform(0.10, 0.17)
    cft = cf * rng.uniform(0.35, 0.7)
    fsweep = math.radians(rng.uniform(25.0, 50.0))
    y_fte = Lf / 2 - rng.uniform(0.0, 0.03)
    y_fle = y_fte - cf
    z_r = top_z(y_fle + 0.5 * cf)
    embed = 0.6 * rf
    y_tle = y_fle + hf * math.tan(fsweep)
    tf = 0.1 * cf
    fin = []
    for le, c, z in ((y_fle, cf, z_r - embed), (y_tle, cft, z_r + hf)):
        t = tf * c / cf
        fin += [(0.0, le, z), (t / 2, le + 0.3 * c, z), (-t / 2, le + 0.3 * c, z), (0.0, le + c, z)]
    P.add(hull_mesh(np.array(fin)), tail_color)
    # the leading edge crosses the fuselage top near y_fle: the keypoint is the LE point at that height
    z_lo = top_z(y_fle)
    f = (z_lo - (z_r - embed)) / (hf + embed)
    rudder_lower = (0.0, y_fle + f * (y_tle - y_fle), z_lo)
    rudder_upper = (0.0, y_tle + cft, z_r + hf)
    # horizontal stabilisers (T-tail sometimes)
    Sh = rng.uniform(0.11, 0.2)
    ch = rng.uniform(0.07, 0.12)
    t_tail = rng.random() < 0.2
    hsweep = math.radians(rng.uniform(10.0, 35.0))
    if t_tail:
        y_hle, z_h = y_tle + 0.1 * cft, z_r + hf - 0.005
        ch = min(ch, 0.9 * cft + 0.04)
    else:
        y_hle = Lf / 2 - ch - rng.uniform(0.0, 0.04)
        z_h = centre_z(y_hle + 0.5 * ch) + rng.uniform(-0.2, 0.3) * rf
    hV, hF, htip = _wing(Sh, y_hle, ch, ch * rng.uniform(0.4, 0.7), hsweep, z_h, math.radians(rng.uniform(0, 6)), 0.1)
    P.add((hV, hF), tail_color if rng.random() < 0.5 else wing_color, mirrored=True)

    kp = {
        "noselanding": (0.0, ys[2], zcs[2] - rs[2] * ez + _IN),
        "tail": (0.0, ys[-1] - _IN, zcs[-1]),
        "rudder_upper": (0.0, rudder_upper[1] - 1.5 * _IN, rudder_upper[2] - _IN),
        "rudder_lower": (0.0, rudder_lower[1] + 1.5 * _IN, rudder_lower[2]),
        "right_wing": tuple(tip - [_IN, 0.0, 0.0]),
        "right_elevator": tuple(htip - [_IN, 0.0, 0.0]),
    }
    # texture: cockpit windows, a row of cabin windows, a cheat line, and a random pattern
    zc_body = 0.0
    layers = [
        ("solid", None, 0.8, (np.array([0.0, ys[2], zcs[2] + 0.2 * rf]), np.array([rf, ys[4], 1.0]))),
        ("stripes", (np.array([0.0, 1.0, 0.0]), float(rng.uniform(50, 80)), 0.0, 0.5), 0.7,
         (np.array([0.55 * rf, ys[5], zc_body + 0.2 * rf]), np.array([rf * 1.1, y_t0, zc_body + 0.45 * rf]))),
    ]
    if rng.random() < 0.6:
        layers.append(("solid", None, float(rng.uniform(0.3, 0.6)),
                       (np.array([0.0, -1.0, zc_body - 0.15 * rf]), np.array([1.0, 1.0, zc_body + 0.05 * rf]))))
    layers += pattern_layers(rng, 0.5, n=1, amp=(0.15, 0.35))
    return P, kp, layers


def _sofa(rng: np.random.Generator):
    P = MeshParts()
    Wd = rng.uniform(0.38, 0.6)  # half-width (x)
    D = rng.uniform(0.32, 0.44)  # depth (y)
    fh = rng.uniform(0.0, 0.06) if rng.random() < 0.6 else 0.0  # feet height
    hs = fh + rng.uniform(0.16, 0.24)  # seat top
    ct = rng.uniform(0.04, 0.08)  # seat cushion thickness
    hb = rng.uniform(0.16, 0.32)  # back height above the seat
    bt = rng.uniform(0.07, 0.13)  # back thickness
    tilt = math.radians(rng.uniform(0.0, 12.0))
    has_arms = rng.random() < 0.85
    aw = rng.uniform(0.05, 0.11) if has_arms else 0.0
    ha = rng.uniform(0.04, 0.18)  # arm height above the seat
    n_cush = int(rng.integers(1, 4))
    fabric = random_color(rng, s=(0.1, 0.8), v=(0.3, 0.9))
    u = rng.random()
    cushion = fabric if u < 0.3 else (vary_color(rng, fabric, 0.2) if u < 0.8 else random_color(rng, s=(0.1, 0.8)))
    foot_color = vary_color(rng, (0.25, 0.17, 0.1), 0.08)
    dy = (hs + hb - fh) * math.tan(tilt)
    yb_front = D / 2 - dy - bt  # back's front face at its bottom

    def yfront_back(z):
        return yb_front + (z - fh) / (hs + hb - fh) * dy

    # base (under the cushions), back, arms
    P.add(box_mesh((-Wd + aw - 0.002, -D / 2, fh), (Wd - aw + 0.002, yb_front + 0.01, hs - ct)), fabric)
    poly = [(yb_front, fh), (yb_front + bt, fh), (D / 2, hs + hb), (D / 2 - bt, hs + hb)]
    P.add(prism_yz(-Wd, Wd, poly), fabric)
    if has_arms:
        y_arm_back = yfront_back(hs + ha) + 0.02
        P.add(box_mesh((Wd - aw, -D / 2, fh), (Wd, y_arm_back, hs + ha)), fabric, mirrored=True)
        if rng.random() < 0.4:  # rolled arm
            rr = aw * 0.6
            rings = np.stack([ring_y(Wd - aw / 2, yy, hs + ha, rr) for yy in (-D / 2 - 0.005, y_arm_back)])
            P.add(loft(rings), fabric, mirrored=True)
    # cushions: lofts along x of rounded (superellipse) sections, soft ends
    xi = Wd - aw
    back_cush = rng.random() < 0.6
    bct = rng.uniform(0.05, 0.08) if back_cush else 0.0
    y_seat_back = yfront_back(hs) - bct + 0.01
    yc, hy = 0.5 * (-D / 2 - 0.01 + y_seat_back), 0.5 * (y_seat_back + D / 2 + 0.01)
    zc, hz = hs - ct / 2, ct / 2
    pc = 5.0
    rr = min(0.02, 0.2 * xi / n_cush)
    edges = np.linspace(-xi, xi, n_cush + 1)
    gap = 0.004
    bz0, bz1 = hs - 0.002, hs + hb * rng.uniform(0.75, 0.9)
    for a, b in zip(edges[:-1], edges[1:]):
        lo = a + (gap if a > -xi else 0.0)
        hi = b - (gap if b < xi else 0.0)
        P.add(loft(np.stack([section_x(x, yc, zc, f * hy, f * hz, pc) for x, f in
                              ((lo, 0.85), (lo + rr, 1.0), (hi - rr, 1.0), (hi, 0.85))])), cushion)
        if back_cush:
            # leaning with the back: centre line from its bottom to its top, section across it
            c0 = np.array([yfront_back(bz0) - bct / 2, bz0])
            c1 = np.array([yfront_back(bz1) - bct / 2, bz1])
            mid, half = 0.5 * (c0 + c1), 0.5 * np.linalg.norm(c1 - c0)
            ang = math.atan2(c1[0] - c0[0], c1[1] - c0[1])
            P.add(loft(np.stack([section_x(x, mid[0], mid[1], f * bct / 2, f * half, pc, angle=ang) for x, f in
                                  ((lo, 0.85), (lo + rr, 1.0), (hi - rr, 1.0), (hi, 0.85))])), cushion)
    if fh > 0.005:
        fs = rng.uniform(0.015, 0.03)
        for ys in (-D / 2 + 0.02, yb_front + bt - 0.02):
            P.add(box_mesh((Wd - 0.02 - 2 * fs, ys - fs, 0.0), (Wd - 0.02, ys + fs, fh + 0.002)), foot_color, mirrored=True)

    def seat_top(y):  # top of the seat cushions' section at y
        return zc + superellipse_z(y - yc, hy, hz, pc)

    y_sf, y_sb = -D / 2 + 0.01, y_seat_back - 0.02  # the seat's front and back edges, just inside
    kp = {
        "front_bottom_right": (Wd - _IN, -D / 2 + _IN, fh + _IN),
        "right_bottom_back": (Wd - _IN, yb_front + bt - _IN, fh + _IN),
        "seat_bottom_right": (xi - rr, y_sf, seat_top(y_sf) - _IN),
        "seat_top_right": (xi - rr, y_sb, seat_top(y_sb) - _IN),
        "top_right_corner": (Wd - _IN, D / 2 - bt / 2, hs + hb - _IN),
    }
    region = (np.array([0.0, -D, hs - ct - 0.002]), np.array([xi + 0.001, D, hs + hb]))
    layers = pattern_layers(rng, Wd, region=region, amp=(0.25, 0.5))
    layers += pattern_layers(rng, Wd, n=1, amp=(0.1, 0.3))
    return P, kp, layers


def _tvmonitor(rng: np.random.Generator):
    P = MeshParts()
    crt = rng.random() < 0.3
    Wm = rng.uniform(0.3, 0.45)  # half-width
    aspect = rng.uniform(1.25, 1.35) if crt else rng.uniform(1.5, 1.8)
    Hm = 2 * Wm / aspect
    bez = rng.uniform(0.012, 0.045)
    bezel = np.full(3, rng.choice([0.08, 0.15, 0.6, 0.85])) if rng.random() < 0.7 else random_color(rng)
    bezel = vary_color(rng, bezel, 0.04)
    z0 = 0.0
    stand = crt or rng.random() < 0.8
    stand_h = 0.0
    if stand:
        stand_h = rng.uniform(0.02, 0.05) if crt else rng.uniform(0.08, 0.2)
    zb, zt = z0 + stand_h, z0 + stand_h + Hm
    yf = 0.0
    if crt:
        dp = rng.uniform(0.06, 0.1)
        P.add(box_mesh((-Wm, yf, zb), (Wm, yf + dp, zt)), bezel)
        depth = rng.uniform(0.25, 0.45)
        sx, sz = rng.uniform(0.5, 0.7), rng.uniform(0.5, 0.7)
        zc = 0.5 * (zb + zt) + rng.uniform(0.0, 0.08) * Hm
        bx, bz0, bz1 = Wm * sx, zc - 0.5 * Hm * sz, zc + 0.5 * Hm * sz
        pts = [(s * Wm * 0.95, yf + dp - 0.005, z) for s in (1, -1) for z in (zb + 0.01, zt - 0.01)]
        pts += [(s * bx, yf + dp + depth, z) for s in (1, -1) for z in (bz0, bz1)]
        P.add(hull_mesh(np.array(pts)), bezel * 0.9)
        back = {"back_top_right": (bx, yf + dp + depth, bz1), "back_bottom_right": (bx, yf + dp + depth, bz0)}
        P.add(box_mesh((-0.6 * Wm, yf + 0.05, z0), (0.6 * Wm, yf + dp + depth * 0.7, zb + 0.002)), bezel * 0.8)
    else:
        dp = rng.uniform(0.02, 0.05)
        P.add(box_mesh((-Wm, yf, zb), (Wm, yf + dp, zt)), bezel)
        # the electronics box behind the panel carries the back keypoints
        rx, rz0, rz1 = Wm * rng.uniform(0.45, 0.8), zb + Hm * rng.uniform(0.1, 0.25), zt - Hm * rng.uniform(0.1, 0.3)
        rd = rng.uniform(0.05, 0.1)
        P.add(box_mesh((-rx, yf + dp - 0.005, rz0), (rx, yf + dp + rd, rz1)), bezel * 0.9)
        back = {"back_top_right": (rx, yf + dp + rd, rz1), "back_bottom_right": (rx, yf + dp + rd, rz0)}
        if stand:
            nw = rng.uniform(0.03, 0.07)
            ny = yf + dp + rd + 0.01
            P.add(box_mesh((-nw, ny - 0.02, z0), (nw, ny + 0.02, zb + 0.3 * Hm)), bezel * 0.85)
            if rng.random() < 0.5:
                bw, bd = rng.uniform(0.15, 0.3), rng.uniform(0.12, 0.2)
                P.add(box_mesh((-bw, ny - bd / 2, z0), (bw, ny + bd / 2, z0 + 0.015)), bezel * 0.85)
            else:
                rings = np.stack([ring_z(0.0, ny, z0, rng.uniform(0.1, 0.16)), ring_z(0.0, ny, z0 + 0.015, rng.uniform(0.08, 0.1))])
                P.add(loft(rings), bezel * 0.85)
    # screen: a thin panel in front of the bezel showing a random picture (or switched off)
    screen_on = rng.random() < 0.85
    screen = random_color(rng, s=(0.2, 0.9), v=(0.55, 0.95)) if screen_on else vary_color(rng, (0.06, 0.08, 0.1), 0.04)
    P.add(box_mesh((-Wm + bez, yf - 0.004, zb + bez * 1.2), (Wm - bez, yf + 0.01, zt - bez)), screen)
    kp = {"front_top_right": (Wm - _IN, yf + _IN, zt - _IN), "front_bottom_right": (Wm - _IN, yf + _IN, zb + _IN)}
    kp.update({k: (v[0] - _IN, v[1] - _IN, v[2] + (_IN if "bottom" in k else -_IN)) for k, v in back.items()})
    region = (np.array([0.0, yf - 0.005, zb + bez * 1.2]), np.array([Wm - bez, yf - 0.003, zt - bez]))
    layers = pattern_layers(rng, Wm, n=2, region=region, amp=(0.4, 0.8)) if screen_on else []
    layers += pattern_layers(rng, Wm, n=1, amp=(0.15, 0.3))
    return P, kp, layers


BUILDERS: dict[str, Callable] = {
    "car": _car,
    "chair": _chair,
    "aeroplane": _aeroplane,
    "sofa": _sofa,
    "tvmonitor": _tvmonitor,
}
