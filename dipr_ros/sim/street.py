"""The procedural outdoor street the LiDAR simulator scans (:func:`make_street_scene`)."""

from __future__ import annotations

import numpy as np

from .scene import Ground, Profile1D, Scene, SceneBuilder


def _street_ground(rng: np.random.Generator, length: float, road: dict) -> Ground:
    """Rolling terrain along x and a cross profile with road crown, curbs and sidewalks."""
    knots = np.arange(-200.0, length + 200.0 + 1e-9, 30.0)
    knots[1:-1] += rng.uniform(-6.0, 6.0, len(knots) - 2)
    slopes = rng.uniform(-0.04, 0.04, len(knots))
    px = Profile1D.spline(knots, slopes)
    px = px.shifted(-float(px.value(0.0)))

    wl, wr = road["half_left"], road["half_right"]
    sl, sr = road["sidewalk_left"], road["sidewalk_right"]
    hl, hr = road["curb_left"], road["curb_right"]
    cw = 0.03  # curb face width (nearly vertical ramp)
    kappa = rng.uniform(0.008, 0.014) / max(wl, wr)
    e = rng.uniform(-0.008, 0.008)
    gl, gr = rng.uniform(0.008, 0.025, 2)
    breaks = [-(wl + sl), -(wl + cw), -wl, wr, wr + cw, wr + sr]
    slopes_y = [-gl, -hl / cw, 2.0 * kappa * wl + e, hr / cw, gr]
    curv = [0.0, 0.0, -kappa, 0.0, 0.0]
    py = Profile1D.chain(breaks, slopes_y, curv)
    py = py.shifted(-float(py.value(0.0)))

    mark_left = -wl + 2.3
    mark_right = wr - 2.3
    lines = np.array(
        [[0.0, 0.07, rng.uniform(8.0, 12.0), 0.35], [mark_left, 0.06, 0.0, 1.0], [mark_right, 0.06, 0.0, 1.0]]
    )
    refl_road, refl_side, refl_line = (float(v) for v in rng.uniform([0.08, 0.2, 0.55], [0.15, 0.3, 0.75]))
    return Ground(
        px, py, refl_road=refl_road, refl_side=refl_side, road_y=(-wl, wr), lines=lines, refl_line=refl_line
    )


def _add_building(b: SceneBuilder, rng, cx, cy, hx, hy, yaw, height, storey, facade):
    """A building box plus facade details; ``facade`` is the local y sign facing the road."""
    z_lo, z_hi = b.footprint_z(cx, cy, hx, hy, yaw)
    base = z_hi
    refl = float(rng.uniform(0.15, 0.6))
    frame = (cx, cy, yaw)
    top = base + height
    b.box(cx, cy, z_lo - 1.0, top, hx, hy, yaw, refl)
    n_storeys = max(int(round(height / storey)), 1)
    fy = facade * hy  # local y of the facade plane

    if n_storeys >= 4 and rng.random() < 0.35:  # set-back upper tier
        inset = rng.uniform(1.5, 4.0)
        w = hx * rng.uniform(0.5, 0.9)
        ox = rng.uniform(-(hx - w), hx - w)
        extra = rng.uniform(3.0, 9.0)
        b.local_box(frame, ox, -facade * inset / 2.0, top - 0.01, top + extra, w, hy - inset / 2.0, refl)
    if rng.random() < 0.3:  # roof structures
        for _ in range(rng.integers(1, 4)):
            w, dpt = rng.uniform(0.6, 2.0, 2)
            lx, ly = rng.uniform(-hx + w, hx - w), rng.uniform(-hy + dpt, hy - dpt)
            b.local_box(frame, lx, ly, top - 0.01, top + rng.uniform(1.0, 3.0), w, dpt, 0.4)
    if rng.random() < 0.35:  # pilasters
        spacing = rng.uniform(3.0, 5.0)
        prot, w = rng.uniform(0.2, 0.5), rng.uniform(0.15, 0.3)
        xs = np.arange(-hx + w, hx - w + 1e-9, spacing)[:9]
        for lx in xs:
            b.local_box(frame, lx, fy + facade * prot / 2.0, z_lo - 0.5, top, w, prot / 2.0, refl)
    if n_storeys >= 2 and rng.random() < 0.4:  # balconies with solid parapets
        bay = rng.uniform(3.5, 5.5)
        w, dpt = rng.uniform(0.8, 1.4), rng.uniform(0.9, 1.5)
        xs = np.arange(-hx + bay / 2.0, hx - bay / 2.0 + 1e-9, bay)
        count = 0
        for k in range(1, n_storeys):
            for lx in xs:
                if count < 14 and rng.random() < 0.6:
                    z0 = base + k * storey
                    b.local_box(frame, lx, fy + facade * dpt / 2.0, z0, z0 + 1.05, w, dpt / 2.0, refl * 0.8)
                    count += 1
    if rng.random() < 0.3:  # ground-floor awning
        w, dpt = hx * rng.uniform(0.3, 0.9), rng.uniform(1.2, 2.0)
        z0 = base + rng.uniform(2.6, 3.2)
        lx, thick = rng.uniform(-(hx - w), hx - w), rng.uniform(0.1, 0.25)
        b.local_box(
            frame, lx, fy + facade * dpt / 2.0, z0, z0 + thick, w, dpt / 2.0, float(rng.uniform(0.3, 0.8))
        )
    if rng.random() < 0.35:  # entrance steps
        w, dpt = rng.uniform(1.0, 1.6), rng.uniform(0.6, 1.0)
        lx = rng.uniform(-(hx - w), hx - w)
        for step in range(int(rng.integers(1, 3))):
            ext = dpt * (2 - step) / 2.0
            b.local_box(
                frame, lx, fy + facade * ext / 2.0, z_lo - 0.5, base + 0.16 * (step + 1), w, ext / 2.0, 0.3
            )
    if rng.random() < 0.3:  # cornice
        prot = rng.uniform(0.3, 0.6)
        z0 = top - rng.uniform(0.4, 0.8)
        b.local_box(frame, 0.0, fy + facade * prot / 2.0, z0, top, hx, prot / 2.0, refl)


def _add_building_row(b: SceneBuilder, rng, side, y_front, x0, x1, gaps, depth, heights, front=True):
    """Buildings along one side of the street between ``x0`` and ``x1``; returns alley gaps."""
    alleys = []
    x = x0
    while x < x1:
        blocked = [g for g in gaps if g[0] - 1.0 <= x < g[1]]
        if blocked:
            x = blocked[0][1]
            continue
        if front and rng.random() < 0.2:
            gap = rng.uniform(2.5, 8.0)
            alleys.append((x, x + gap))
            x += gap
        elif not front and rng.random() < 0.4:
            x += rng.uniform(10.0, 35.0)
            continue
        width = rng.uniform(8.0, 28.0) if front else rng.uniform(15.0, 40.0)
        nxt = [g[0] for g in gaps if g[0] > x]
        if nxt and x + width > min(nxt):
            width = min(nxt) - x
            if width < 5.0:
                x = min(nxt)
                continue
        dpt = rng.uniform(*depth)
        storey = rng.uniform(2.9, 3.6)
        height = storey * int(rng.integers(*heights))
        hx, hy = width / 2.0, dpt / 2.0
        setback = rng.uniform(0.0, 3.0) if rng.random() < 0.5 else rng.uniform(0.0, 0.4)
        yaw = 0.0
        if front and rng.random() < 0.12:
            yaw = float(np.deg2rad(rng.uniform(10.0, 30.0)) * rng.choice([-1.0, 1.0]))
            hx, hy = min(hx, 9.0), min(hy, 7.0)
        # Push the footprint back until its road-side extent clears the facade line.
        reach = abs(np.sin(yaw)) * hx + np.cos(yaw) * hy
        cx = x + width / 2.0
        cy = side * (y_front + setback + reach)
        _add_building(b, rng, cx, cy, hx, hy, yaw, height, storey, -side)
        x += width + (rng.uniform(0.0, 0.3) if rng.random() < 0.3 else 0.0)
    return alleys


def _add_car(b: SceneBuilder, rng, x_start, y, heading):
    """A parked car (body + cabin) or a van starting at ``x_start``; returns its length."""
    refl = float(rng.uniform(0.2, 0.9))
    c, s = np.cos(heading), np.sin(heading)
    if rng.random() < 0.15:
        length, width, h = rng.uniform(4.8, 6.0), rng.uniform(1.9, 2.1), rng.uniform(1.8, 2.3)
        total = length + 0.8
        x = x_start + total / 2.0 - 0.4 * c
        z = b.gz(x, y)
        b.box(x, y, z + 0.2, z + h, length / 2.0, width / 2.0, heading, refl)
        hood = length / 2.0 + 0.4
        b.box(x + c * hood, y + s * hood, z + 0.25, z + 1.0, 0.4, width / 2.0 * 0.95, heading, refl)
        return total
    length, width = rng.uniform(3.8, 5.0), rng.uniform(1.7, 1.9)
    body = rng.uniform(0.6, 0.8)
    x = x_start + length / 2.0
    z = b.gz(x, y) + 0.18
    b.box(x, y, z, z + body, length / 2.0, width / 2.0, heading, refl)
    cab_l = length * rng.uniform(0.42, 0.58)
    off = -rng.uniform(0.05, 0.3) * length
    b.box(
        x + c * off,
        y + s * off,
        z + body - 0.01,
        z + body + rng.uniform(0.45, 0.6),
        cab_l / 2.0,
        width / 2.0 * rng.uniform(0.85, 0.93),
        heading,
        refl * 0.7,
    )
    return length


def _add_tree(b: SceneBuilder, rng, x, y):
    """A trunk plus one or two crown ellipsoids."""
    z = b.gz(x, y)
    r, h = rng.uniform(0.12, 0.3), rng.uniform(1.8, 3.5)
    b.cylinder(x, y, z - 0.5, z + h + 0.3, r, float(rng.uniform(0.3, 0.5)))
    rx, ry, rz = rng.uniform(1.2, 3.0), rng.uniform(1.2, 3.0), rng.uniform(1.2, 2.8)
    refl = float(rng.uniform(0.35, 0.6))
    ox, oy = rng.uniform(-0.3, 0.3, 2)
    b.ellipsoid(x + ox, y + oy, z + h + 0.7 * rz, rx, ry, rz, refl)
    if rng.random() < 0.3:
        b.ellipsoid(x, y, z + h + 1.6 * rz, 0.6 * rx, 0.6 * ry, 0.7 * rz, refl)


def _add_pole(b: SceneBuilder, rng, x, y, side):
    """A lamp post with an arm over the road, or a traffic sign."""
    z = b.gz(x, y)
    if rng.random() < 0.65:
        h, r = rng.uniform(6.0, 9.0), rng.uniform(0.07, 0.12)
        b.cylinder(x, y, z - 0.5, z + h, r, 0.45)
        arm = rng.uniform(1.2, 2.2)
        b.box(x, y - side * arm / 2.0, z + h - 0.12, z + h, 0.06, arm / 2.0, 0.0, 0.45)
        b.box(x, y - side * arm, z + h - 0.3, z + h - 0.05, 0.25, 0.15, 0.0, 0.7)
    else:
        h = rng.uniform(2.2, 3.0)
        b.cylinder(x, y, z - 0.5, z + h, 0.04, 0.5)
        b.box(x, y, z + h - 0.65, z + h, 0.03, 0.3, float(rng.uniform(-0.3, 0.3)), 0.9)


def _add_sidewalk_furniture(b: SceneBuilder, rng, side, w, s, x0, x1, gaps):
    """Trees, poles, bins, benches and bushes along one sidewalk."""

    def free(x):
        return not any(g[0] - 2.0 <= x <= g[1] + 2.0 for g in gaps)

    x = x0 + rng.uniform(0.0, 10.0)
    while x < x1:  # trees
        if free(x) and rng.random() < 0.7:
            _add_tree(b, rng, x, side * (w + rng.uniform(0.9, min(1.6, s - 0.6))))
        x += rng.uniform(7.0, 14.0)
    x = x0 + rng.uniform(0.0, 20.0)
    while x < x1:  # poles
        if free(x):
            _add_pole(b, rng, x, side * (w + 0.4), side)
        x += rng.uniform(22.0, 35.0)
    x = x0 + rng.uniform(0.0, 15.0)
    while x < x1:  # bins, benches, bollards
        y = side * (w + s - rng.uniform(0.5, 1.0))
        z = b.gz(x, y)
        u = rng.random()
        if not free(x):
            pass
        elif u < 0.35:
            h, yaw = rng.uniform(0.8, 1.1), float(rng.uniform(-0.5, 0.5))
            b.box(x, y, z - 0.1, z + h, 0.3, 0.3, yaw, 0.5)
        elif u < 0.6:
            hw = rng.uniform(0.8, 1.1)
            b.box(x, y, z + 0.4, z + 0.47, hw, 0.22, 0.0, 0.35)
            b.box(x, y + side * 0.22, z + 0.45, z + 0.9, hw, 0.03, 0.0, 0.35)
        elif u < 0.8:
            for k in range(int(rng.integers(2, 5))):
                b.cylinder(x + 1.4 * k, side * (w + 0.25), z - 0.3, z + 0.9, 0.08, 0.6)
        else:
            b.cylinder(x, y, z - 0.2, z + rng.uniform(0.6, 1.0), rng.uniform(0.3, 0.5), 0.4)
        x += rng.uniform(6.0, 20.0)


def _add_bushes_and_walls(b: SceneBuilder, rng, side, y_back, x0, x1, alleys, gaps):
    """Bushes and low walls at the back of a sidewalk, and walls closing some alleys."""
    x = x0 + rng.uniform(0.0, 8.0)
    while x < x1:
        y = side * (y_back + rng.uniform(0.3, 1.5))
        if rng.random() < 0.5 and not any(g[0] <= x <= g[1] for g in gaps):
            rx, ry, rz = rng.uniform(0.5, 1.3, 3)
            b.ellipsoid(x, y, b.gz(x, y) + 0.3 * rz, rx, ry, rz * 0.8, float(rng.uniform(0.4, 0.6)))
        x += rng.uniform(4.0, 15.0)
    for a0, a1 in alleys:
        if rng.random() < 0.6:
            y = side * (y_back + rng.uniform(0.5, 3.0))
            h = rng.uniform(1.2, 2.5)
            z_lo, _ = b.footprint_z((a0 + a1) / 2.0, y, (a1 - a0) / 2.0, 0.15, 0.0)
            z_top = b.gz((a0 + a1) / 2.0, y) + h
            if rng.random() < 0.5:  # wall with a gate opening
                g0 = rng.uniform(a0, a1 - 1.0)
                for lo, hi in ((a0, g0), (g0 + 1.0, a1)):
                    if hi - lo > 0.3:
                        b.box((lo + hi) / 2.0, y, z_lo - 0.5, z_top, (hi - lo) / 2.0, 0.12, 0.0, 0.3)
            else:
                b.box((a0 + a1) / 2.0, y, z_lo - 0.5, z_top, (a1 - a0) / 2.0, 0.12, 0.0, 0.3)
    n_walls = int(rng.integers(1, 4))
    for _ in range(n_walls):  # free-standing low walls / fences along the property line
        x = rng.uniform(x0, x1)
        length = rng.uniform(6.0, 20.0)
        if any(g[0] - length <= x <= g[1] for g in gaps):
            continue
        y = side * (y_back + 0.15)
        z_lo, _ = b.footprint_z(x, y, length / 2.0, 0.1, 0.0)
        b.box(x, y, z_lo - 0.5, b.gz(x, y) + rng.uniform(0.5, 1.3), length / 2.0, 0.1, 0.0, 0.35)


def make_street_scene(seed: int, length: float = 300.0, width: float = 80.0) -> Scene:
    """Procedural street along +x, ``length`` long and about ``width`` wide.

    The road is centred on ``y = 0`` (asymmetric half widths of 6.5-8.5 m),
    with parking lanes, curbs, sidewalks, rows of buildings with facade
    details (set-backs, pilasters, balconies, awnings, steps), one or two
    cross streets, a sparser back row of taller buildings, parked cars, trees,
    poles, street furniture, bushes and walls. ``scene.meta`` holds the road
    layout, including ``drive_y``: the lateral band where a sensor may drive.
    """
    rng = np.random.default_rng(seed)
    road = dict(
        half_left=float(rng.uniform(6.5, 8.5)),
        half_right=float(rng.uniform(6.5, 8.5)),
        sidewalk_left=float(rng.uniform(2.5, 5.0)),
        sidewalk_right=float(rng.uniform(2.5, 5.0)),
        curb_left=float(rng.uniform(0.1, 0.18)),
        curb_right=float(rng.uniform(0.1, 0.18)),
    )
    ground = _street_ground(rng, length, road)
    b = SceneBuilder(ground)
    x0, x1 = -30.0, length + 30.0
    n_cross = int(rng.integers(1, 3))
    cross = []
    for k in range(n_cross):
        xc = length * (k + 1) / (n_cross + 1) + rng.uniform(-20.0, 20.0)
        wc = rng.uniform(12.0, 18.0)
        cross.append((xc - wc / 2.0, xc + wc / 2.0, int(rng.choice([-1, 1, 0]))))  # 0: both sides
    half_width = width / 2.0
    sides = ((-1, road["half_left"], road["sidewalk_left"]), (1, road["half_right"], road["sidewalk_right"]))
    for side, w, s in sides:
        gaps = [(g0, g1) for g0, g1, gs in cross if gs in (0, side)]
        y_front = w + s
        alleys = _add_building_row(b, rng, side, y_front, x0, x1, gaps, (8.0, 16.0), (2, 9))
        back_front = min(y_front + 19.0, half_width - 8.0)
        _add_building_row(b, rng, side, back_front, x0, x1, gaps, (6.0, 10.0), (4, 13), front=False)
        _add_sidewalk_furniture(b, rng, side, w, s, x0, x1, gaps)
        _add_bushes_and_walls(b, rng, side, y_front, x0, x1, alleys, gaps)
        xc = x0 + rng.uniform(0.0, 6.0)
        while xc < x1:  # parked cars
            if rng.random() < 0.6 and not any(g[0] - 3.0 <= xc <= g[1] + 3.0 for g in gaps):
                flip = np.pi if rng.random() < 0.5 else 0.0
                heading = float(rng.normal(0.0, np.deg2rad(2.0)) + flip)
                xc += _add_car(b, rng, xc, side * (w - 1.15 + rng.normal(0.0, 0.1)), heading)
                xc += rng.uniform(0.8, 3.0)
            else:
                xc += rng.uniform(3.0, 10.0)
    meta = dict(
        kind="street",
        seed=int(seed),
        length=float(length),
        width=float(width),
        x_range=(0.0, float(length)),
        road=road,
        drive_y=(-(road["half_left"] - 2.8), road["half_right"] - 2.8),
        cross_streets=[(float(a), float(c)) for a, c, _ in cross],
    )
    return b.scene(meta)
