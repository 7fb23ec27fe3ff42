"""Fast tests of agf_net.figures on small hand-made networks (no physics computed)."""
import time

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from PIL import Image

from agf_net import figures as F
from agf_net.box import Box
from agf_net.network import ACTIVE, CONSTRICTED, INACTIVE, Network, build_bonds

EDGE_DISK = 0


def small_net(periodic=(True, False), corner=False):
    """30 disks in an 8x8 box; disk 0 crosses the x = 0 edge, no other disk touches an edge."""
    xs = 1.2 + 1.3 * np.arange(5)          # 1.2 .. 6.4, radius <= 0.55: inside (0, 8)
    ys = 1.0 + 1.2 * np.arange(6)          # 1.0 .. 7.0
    pos = np.array([(x, y) for y in ys for x in xs], dtype=float)   # 30 disks
    pos[EDGE_DISK] = (0.2, 4.0) if not corner else (0.2, 0.2)
    diam = np.where(np.arange(30) % 2 == 0, 1.0, 1.1)
    if corner:
        pos[1:, 1] = np.clip(pos[1:, 1], 1.0, 6.8)
    box = Box([8.0, 8.0], periodic)
    state = np.full(30, ACTIVE, dtype=np.int8)
    state[20:] = INACTIVE
    state[[3, 7, 11]] = CONSTRICTED
    return Network(pos, diam, build_bonds(pos, diam, box, 1.1), box, state=state)


def stress_of(net):
    s = np.linspace(-0.3, 0.6, net.n)      # disk 0 most compressive, disk N-1 most tensile
    return s


def axes():
    fig = Figure(figsize=(3, 3))
    FigureCanvasAgg(fig)
    return fig.add_subplot()


def n_colours(path):
    img = np.asarray(Image.open(path).convert("RGB"))
    assert img.size > 0
    return len(np.unique(img.reshape(-1, 3), axis=0))


def check_png(path, min_colours=5):
    assert path.exists() and path.stat().st_size > 0
    assert n_colours(path) >= min_colours


# ----------------------------------------------------------------------------
def test_images_and_count():
    net = small_net()
    centres, idx = F.configuration_images(net)
    assert len(idx) == net.n + 1
    assert idx[-1] == EDGE_DISK
    np.testing.assert_allclose(centres[-1], net.pos[EDGE_DISK] + [8.0, 0.0])
    ax = axes()
    F.draw_configuration(ax, net)
    coll = ax.collections[-1]
    assert len(coll.get_offsets()) == net.n + 1
    assert len(coll.get_facecolors()) == net.n + 1
    lo, hi = ax.get_xlim()
    assert (lo, hi) == (0.0, 8.0)


def test_corner_images_doubly_periodic():
    net = small_net(periodic=(True, True), corner=True)
    centres, idx = F.configuration_images(net)
    assert np.sum(idx == EDGE_DISK) == 4        # itself + x, y and diagonal images
    assert len(idx) == net.n + 3


def test_unwrapped_positions_are_wrapped():
    net = small_net()
    shifted = net.with_positions(net.pos + [16.0, 0.0])
    c1, i1 = F.configuration_images(net)
    c2, i2 = F.configuration_images(shifted)
    np.testing.assert_array_equal(i1, i2)
    np.testing.assert_allclose(c1, c2, atol=1e-12)


def test_state_colours_follow_key():
    net = small_net()
    ax = axes()
    F.draw_configuration(ax, net, mode="state")
    coll = ax.collections[-1]
    face = coll.get_facecolors()
    for code in (INACTIVE, ACTIVE, CONSTRICTED):
        rows = face[net.state[coll.disk_index] == code]
        assert len(rows)
        np.testing.assert_allclose(rows, np.tile(to_rgba(F.STATE_COLORS[code]), (len(rows), 1)))
    # blue active, brown constricted, gray inactive
    r, g, b, _ = to_rgba(F.STATE_COLORS[ACTIVE])
    assert b > r and b > g
    r, g, b, _ = to_rgba(F.STATE_COLORS[CONSTRICTED])
    assert r > g > b
    r, g, b, _ = to_rgba(F.STATE_COLORS[INACTIVE])
    assert max(r, g, b) - min(r, g, b) < 0.05


def test_state_override_and_image_has_same_colour():
    net = small_net()
    st = np.zeros(net.n, dtype=np.int8)
    st[EDGE_DISK] = CONSTRICTED
    ax = axes()
    F.draw_configuration(ax, net, state=st)
    face = ax.collections[-1].get_facecolors()
    brown = to_rgba(F.STATE_COLORS[CONSTRICTED])
    np.testing.assert_allclose(face[EDGE_DISK], brown)
    np.testing.assert_allclose(face[-1], brown)        # its periodic image


def test_stress_colouring_red_tensile_blue_compressive():
    net = small_net()
    s = stress_of(net)
    ax = axes()
    F.draw_configuration(ax, net, stress=s, mode="stress")
    coll = ax.collections[-1]
    face = coll.get_facecolors()
    t, c = int(np.argmax(s)), int(np.argmin(s))
    r, g, b, _ = face[t]
    assert r > 0.35 and r > b + 0.2 and r > g + 0.2                # red-ish
    r, g, b, _ = face[c]
    assert b > 0.3 and b > r + 0.2 and b > g + 0.1                 # blue-ish
    assert coll.stress_scales == pytest.approx((0.3, 0.6))
    v, sc, st = F.stress_color_values(s)
    assert v.min() == -1.0 and v.max() == 1.0 and (sc, st) == pytest.approx((0.3, 0.6))
    # the two scales are separate: -0.15 is half compressive, +0.3 half tensile
    v, _, _ = F.stress_color_values(np.array([-0.3, -0.15, 0.3, 0.6]))
    np.testing.assert_allclose(v, [-1, -0.5, 0.5, 1])


def test_stress_band_only():
    net = small_net()
    s = stress_of(net)          # the most tensile disks are inactive (index >= 20)
    ax = axes()
    F.draw_configuration(ax, net, stress=s, mode="stress", band=True)
    coll = ax.collections[-1]
    face = coll.get_facecolors()
    band = net.state != INACTIVE
    assert coll.stress_scales[1] == pytest.approx(s[band].max())
    outside = face[~band[coll.disk_index]]
    np.testing.assert_allclose(outside, np.tile(to_rgba(F.OUTSIDE_BAND_COLOR), (len(outside), 1)))


def test_draw_configuration_png(tmp_path):
    net = small_net()
    out = tmp_path / "c.png"
    fig = F.draw_configuration(None, net, out=out)
    assert isinstance(fig, Figure)
    check_png(out)


def test_bad_input_raises():
    net = small_net()
    ax = axes()
    with pytest.raises(ValueError):
        F.draw_configuration(ax, net, stress=np.zeros(net.n - 1), mode="stress")
    with pytest.raises(ValueError):
        F.draw_configuration(ax, net, state=np.zeros(net.n + 2))
    with pytest.raises(ValueError):
        F.draw_configuration(ax, net, mode="stress")
    with pytest.raises(ValueError):
        F.draw_configuration(ax, net, mode="colourful")
    with pytest.raises(ValueError):
        F.sorted_stress([(0, np.zeros(5), np.zeros(4))])
    with pytest.raises(ValueError):
        F.stress_extremes([0, 25], {"active": (np.zeros(2), np.zeros(3))})
    with pytest.raises(ValueError):
        F.stress_extremes([0, 25], {"bogus": (np.zeros(2), np.zeros(2))})
    with pytest.raises(ValueError):
        F.population_extremes(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError):
        F.configuration_grid([("β = 0", [("n = 0", "not a network")])])
    with pytest.raises(ValueError):
        F.stress_map([("a", net, np.zeros(3))])


def test_labels():
    assert F.beta_label(1e4) == "β = 10⁴"
    assert F.beta_label(-1e4) == "β = −10⁴"
    assert F.beta_label(10) == "β = 10"
    assert F.beta_label(-10) == "β = −10"
    assert F.beta_label(0) == "β = 0"
    assert F.n_label(25) == "n = 25"


def test_configuration_grid(tmp_path):
    net = small_net()
    rows = {F.beta_label(b): [(F.n_label(n), net) for n in (25, 50, 100)] for b in (1e4, 0, -1e4)}
    out = tmp_path / "grid.png"
    fig = F.configuration_grid(rows, out=out, dpi=60)
    check_png(out)
    disk_axes = [ax for ax in fig.axes if ax.collections]
    assert len(disk_axes) == 9
    assert disk_axes[0].get_title() == "n = 25"
    assert disk_axes[0].get_ylabel() == "β = 10⁴"
    # list input, ragged rows
    fig = F.configuration_grid([("β = 0", [("n = 25", net)]), ("β = 10", [("n = 25", net), ("n = 50", net)])])
    assert len([ax for ax in fig.axes if ax.collections]) == 3


def test_stress_map(tmp_path):
    net = small_net()
    s = stress_of(net)
    out = tmp_path / "smap.png"
    fig = F.stress_map([(F.beta_label(1e4), net, s), (F.beta_label(-1e4), net, -s)], out=out, dpi=60)
    check_png(out, 20)
    assert len([ax for ax in fig.axes if ax.collections and hasattr(ax.collections[-1], "disk_index")]) == 2


def make_series(net):
    rng = np.random.default_rng(0)
    series = []
    for n in (0, 25, 50, 75, 100, 125):
        st = net.state.copy()
        if n == 0:
            st[st == CONSTRICTED] = ACTIVE
        series.append((n, rng.normal(0, 0.1 + n / 500, net.n), st))
    return series


def test_sorted_stress(tmp_path):
    net = small_net()
    series = make_series(net)
    for pressure in (False, True):
        out = tmp_path / f"sorted{pressure}.png"
        fig = F.sorted_stress(series, pressure=pressure, out=out, dpi=60)
        check_png(out, 10)
        ax_act, ax_con, ax_ina = fig.axes[:3]
        lines = [l for l in ax_act.get_lines() if len(l.get_xdata()) > 2]
        assert len(lines) == 6
        y = np.asarray(lines[0].get_ydata())
        assert np.all(np.diff(y) >= 0)                        # sorted ascending
        n, s, st = series[0]
        expect = np.sort(-s[st == ACTIVE] if pressure else s[st == ACTIVE])
        np.testing.assert_allclose(y, expect)
        assert lines[0].get_linestyle() == ":"                # n = 0 dotted
        assert lines[4].get_linestyle() == "-"                # n = 100 solid
        assert to_rgba(lines[4].get_color())[0] > 0.7         # red
        # the n = 0 series has no constricted disk: one line fewer in panel (b)
        assert len([l for l in ax_con.get_lines() if len(l.get_xdata()) > 2]) == 5


def test_population_extremes_and_fig9(tmp_path):
    s = np.array([-1.0, 2.0, 0.5, -0.5, 3.0])
    st = np.array([1, 1, 2, 0, 0])
    ext = F.population_extremes(s, st)
    assert ext["active"] == (-1.0, 2.0)
    assert ext["constricted"] == (0.5, 0.5)
    assert ext["inactive"] == (-0.5, 3.0)
    assert np.all(np.isnan(F.population_extremes(s, np.ones(5, int))["constricted"]))
    net = small_net()
    nv, table = F.extremes_table(make_series(net))
    assert list(nv) == [0, 25, 50, 75, 100, 125]
    assert np.isnan(table["constricted"][0][0])
    for pressure in (False, True):
        out = tmp_path / f"ext{pressure}.png"
        fig = F.stress_extremes(nv, table, pressure=pressure, out=out, dpi=60)
        check_png(out, 10)
        ax = fig.axes[0]
        data = [l for l in ax.get_lines() if len(l.get_xdata()) == len(nv)]
        assert len(data) == 6
        thick = [l for l in data if l.get_linewidth() > 2]
        for l in thick:   # thick = max: red for stress (tensile), blue for pressure (compressive)
            r, _, b, _ = to_rgba(l.get_color())
            assert (b > r) if pressure else (r > b)
        act_max = [l for l in thick if l.get_linestyle() == "-"][0]
        expect = -table["active"][0] if pressure else table["active"][1]
        np.testing.assert_allclose(act_max.get_ydata(), expect)
    # int keys are accepted too
    F.stress_extremes(nv, {1: table["active"], 2: table["constricted"]})


def test_animate_run(tmp_path):
    net = small_net()
    frames = [(net.with_positions(net.pos + [0.3 * k, 0.0]), stress_of(net) * (1 + k)) for k in range(5)]
    for mode in ("state", "stress"):
        out = tmp_path / f"movie_{mode}.gif"
        F.animate_run(frames, out, fps=5, mode=mode)
        assert out.stat().st_size > 0
        im = Image.open(out)
        assert im.n_frames == 5
        im.seek(2)
        arr = np.asarray(im.convert("RGB"))
        assert len(np.unique(arr.reshape(-1, 3), axis=0)) >= 5
    with pytest.raises(ValueError):
        F.animate_run([(net, None)], tmp_path / "x.gif", mode="stress")


def test_animate_subsamples(tmp_path):
    net = small_net()
    frames = [(net.with_positions(net.pos + [0.2 * k, 0.0]), None) for k in range(12)]
    out = tmp_path / "sub.gif"
    F.animate_run(frames, out, max_frames=4, dpi=30)
    assert Image.open(out).n_frames == 4


def test_draw_512_is_fast():
    rng = np.random.default_rng(3)
    L = 24.0
    pos = rng.random((512, 2)) * L
    diam = rng.choice([1.0, 1.1], 512)
    box = Box([L, L], (True, False))
    net = Network(pos, diam, np.zeros((0, 2), dtype=np.int64), box,
                  state=rng.integers(0, 3, 512).astype(np.int8))
    fig = Figure(figsize=(5, 5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    t = time.perf_counter()
    F.draw_configuration(ax, net, stress=rng.normal(size=512), mode="stress")
    fig.canvas.draw()
    assert time.perf_counter() - t < 0.5
