"""Shooting and bouncing rays (clisar.sbr, kernels/sbr.cl): the device tracer against its NumPy twin
and trimesh's ray caster, canonical reflectors against their closed forms at 10 GHz, the
polarimetric signatures of plates, dihedrals and trihedrals, single bounce against physical
optics, convergence in rays per wavelength, and the argument checks."""

import math

import numpy as np
import pytest
import trimesh

import clisar
from clisar.optics import facet_amplitudes, facet_geometry
from clisar.sbr import build_bvh, hv_basis, sbr_rcs, sbr_scattering_centres, trace_rays

C = 299792458.0
F_HZ = 10e9
LAM = C / F_HZ


def target(quads=(), tris=()):
    """Open PEC sheets: each quad as two triangles, each triangle as one, origin at the file's."""
    v, f = [], []
    for q in quads:
        b = len(v)
        v += list(q)
        f += [[b, b + 1, b + 2], [b, b + 2, b + 3]]
    for t in tris:
        b = len(v)
        v += list(t)
        f.append([b, b + 1, b + 2])
    return clisar.Target.from_mesh(trimesh.Trimesh(np.array(v, float), f, process=False), origin="file")


def plate(a):
    return target([[[-a / 2, -a / 2, 0], [a / 2, -a / 2, 0], [a / 2, a / 2, 0], [-a / 2, a / 2, 0]]])


def dihedral(a, b):
    """Two a × b plates in x = 0 and y = 0, seam along z (length b) through the origin."""
    return target([[[0, 0, 0], [a, 0, 0], [a, 0, b], [0, 0, b]], [[0, 0, 0], [0, a, 0], [0, a, b], [0, 0, b]]])


def square_trihedral(a):
    return target([[[0, 0, 0], [a, 0, 0], [a, a, 0], [0, a, 0]], [[0, 0, 0], [0, a, 0], [0, a, a], [0, 0, a]],
                   [[0, 0, 0], [0, 0, a], [a, 0, a], [a, 0, 0]]])


def triangular_trihedral(a):
    return target(tris=[[[0, 0, 0], [a, 0, 0], [0, a, 0]], [[0, 0, 0], [0, a, 0], [0, 0, a]],
                        [[0, 0, 0], [0, 0, a], [a, 0, 0]]])


def db(x):
    return 10 * np.log10(np.abs(x) ** 2)


def po_amplitude(tgt, directions):
    """Physical optics' complex amplitude (the sum :func:`physical_optics_rcs` squares)."""
    geo = facet_geometry(tgt)
    los = -directions / np.linalg.norm(directions, axis=1, keepdims=True)
    a = facet_amplitudes(tgt, None, los, LAM, method="numpy")
    return (a * np.exp(-1j * (4 * math.pi / LAM) * (los @ geo["centroid"].T))).sum(axis=1)


ONE = np.array([F_HZ])
# (name, target, boresight direction, closed-form RCS m²); plates 10–20 λ
CLOSED_FORMS = [
    ("plate 15 λ", plate(0.45), [0, 0, 1.0], 4 * math.pi * 0.45 ** 4 / LAM ** 2),
    ("dihedral 10 λ × 15 λ", dihedral(0.3, 0.45), [1, 1, 0.0], 8 * math.pi * 0.3 ** 2 * 0.45 ** 2 / LAM ** 2),
    ("square trihedral 10 λ", square_trihedral(0.3), [1, 1, 1.0], 12 * math.pi * 0.3 ** 4 / LAM ** 2),
    ("triangular trihedral 20 λ", triangular_trihedral(0.6), [1, 1, 1.0], 4 * math.pi * 0.6 ** 4 / (3 * LAM ** 2)),
]


@pytest.mark.parametrize("name, tgt, direction, want", CLOSED_FORMS, ids=[c[0] for c in CLOSED_FORMS])
def test_closed_forms_at_boresight(name, tgt, direction, want, device):
    s = sbr_rcs(tgt, ONE, np.array([direction]), polarization="full", device=device)
    assert s.shape == (1, 1, 2, 2)
    for r in range(2):
        assert db(s[0, 0, r, r]) == pytest.approx(10 * math.log10(want), abs=0.3), (name, r)  # acceptance: 1 dB
        assert abs(s[0, 0, 1 - r, r]) < 10 ** -1.5 * abs(s[0, 0, r, r])  # no cross-polarisation at boresight


def test_path_signs_follow_image_theory(device):
    """With the reflector's reference point at the origin every path has L = 0, so the sign of the
    return is the polarimetric signature: a plate (one reflection, E → −E) returns +, a trihedral
    (three: E → +E) −; a dihedral returns the field across its seam like the plate (+) and the
    field along it like the trihedral (−). V = θ̂ lies along a vertical seam seen broadside."""
    d = np.array([[0, 0, 1.0]])
    p = sbr_rcs(plate(0.3), ONE, d, polarization="full", device=device)[0, 0]
    t = sbr_rcs(square_trihedral(0.3), ONE, np.array([[1, 1, 1.0]]), polarization="full", device=device)[0, 0]
    dh = sbr_rcs(dihedral(0.3, 0.3), ONE, np.array([[1, 1, 0.0]]), polarization="full", device=device)[0, 0]
    for s, sign in ((p[0, 0], 1), (p[1, 1], 1), (t[0, 0], -1), (t[1, 1], -1), (dh[0, 0], 1), (dh[1, 1], -1)):
        assert sign * s.real > 0.999 * abs(s), s


def test_dihedral_polarisation(device):
    dh = dihedral(0.3, 0.3)
    d = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    s0 = sbr_rcs(dh, ONE, d[None], polarization="full", device=device)[0, 0]
    assert abs(np.degrees(np.angle(s0[0, 0] / s0[1, 1]))) == pytest.approx(180.0, abs=1.0)  # HH and VV opposed
    assert max(db(s0[0, 1]), db(s0[1, 0])) < min(db(s0[0, 0]), db(s0[1, 1])) - 30
    # the seam turned 45° about the line of sight: the return is cross-polarised
    rot = trimesh.transformations.rotation_matrix(math.radians(45.0), d)[:3, :3]
    s45 = sbr_rcs(dh.rotated(rot), ONE, d[None], polarization="full", device=device)[0, 0]
    assert max(db(s45[0, 0]), db(s45[1, 1])) < min(db(s45[0, 1]), db(s45[1, 0])) - 30
    assert db(s45[1, 0]) == pytest.approx(db(s0[0, 0]), abs=0.2)  # all of it, in the other channel
    assert s45[0, 1] == pytest.approx(s45[1, 0], rel=1e-6)  # reciprocity: HV = VH in backscatter alignment
    # the channel names select from the matrix: "HV" transmits H and receives V
    for pol, (r, t) in {"HH": (0, 0), "HV": (1, 0), "VH": (0, 1), "VV": (1, 1)}.items():
        one = sbr_rcs(dh.rotated(rot), ONE, d[None], polarization=pol, device=device)
        assert one.shape == (1, 1) and one[0, 0] == pytest.approx(s45[r, t], rel=1e-12, abs=1e-12)


CONVEX = [("box", clisar.Target.from_mesh(trimesh.creation.box((0.3, 0.2, 0.25)), origin="file"),
           np.array([[1, 0.01, 0.02], [-1, 0.02, -0.01], [0.01, 1, 0.02], [-0.02, -1, 0.01], [0.01, 0.01, 1]])),
          ("icosahedron", clisar.Target.from_mesh(trimesh.creation.icosphere(subdivisions=0, radius=0.3), origin="file"),
           None)]


@pytest.mark.parametrize("name, tgt, dirs", CONVEX, ids=[c[0] for c in CONVEX])
@pytest.mark.parametrize("method", ["device", "numpy"])
def test_single_bounce_equals_physical_optics_on_a_convex_mesh(name, tgt, dirs, method, device):
    if dirs is None:  # within the main lobes of six faces
        dirs = tgt.mesh.face_normals[:6] + 0.02 * np.random.default_rng(2).standard_normal((6, 3))
    po = po_amplitude(tgt, dirs)
    s = sbr_rcs(tgt, ONE, dirs, max_bounces=1, method=method, device=device)[:, 0]
    np.testing.assert_allclose(db(s), db(po), atol=0.1)
    assert np.max(np.abs(s - po) / np.abs(po)) < 0.01  # the phase too
    # nothing bounces twice off a convex body
    np.testing.assert_allclose(sbr_rcs(tgt, ONE, dirs, max_bounces=3, method=method, device=device)[:, 0], s,
                               rtol=1e-12, atol=1e-12)
    vv = sbr_rcs(tgt, ONE, dirs, polarization="full", max_bounces=1, method=method, device=device)[:, 0]
    np.testing.assert_allclose(vv[:, 1, 1], vv[:, 0, 0], rtol=1e-9)  # single bounce: HH = VV, no cross term
    assert np.all(np.abs(vv[:, 0, 1]) < 1e-9 * np.abs(vv[:, 0, 0]))


def test_convergence_in_rays_per_wavelength(device):
    """Off specular, on a sphere of 320 facets, the tubes' edge errors shrink as the tubes do."""
    ico = clisar.Target.from_mesh(trimesh.creation.icosphere(subdivisions=2, radius=0.15), origin="file")
    dirs = np.random.default_rng(1).standard_normal((4, 3))
    po = po_amplitude(ico, dirs)
    err = [np.linalg.norm(sbr_rcs(ico, ONE, dirs, max_bounces=1, rays_per_wavelength=r, device=device)[:, 0] - po)
           / np.linalg.norm(po) for r in (4, 10, 20)]
    assert err[0] > err[1] > err[2]
    assert err[1] < 0.03 and err[2] < err[0] / 3, err
    # and a trihedral's triple bounce towards 12πa⁴/λ²: 0.2 dB off at 3 rays per wavelength
    tri = square_trihedral(0.3)
    off = [abs(db(sbr_rcs(tri, ONE, np.array([[1, 1, 1.0]]), rays_per_wavelength=r, device=device)[0, 0])
               - 10 * math.log10(12 * math.pi * 0.3 ** 4 / LAM ** 2)) for r in (3, 10)]
    assert off[1] < off[0] < 0.3 and off[1] < 0.05, off


@pytest.mark.parametrize("tgt, direction", [(triangular_trihedral(0.3), [1, 0.7, 0.4]),
                                            (dihedral(0.3, 0.3), [1, 1.02, 0.05]),
                                            (square_trihedral(0.3), [0.8, 1.0, 0.6])])
def test_device_matches_numpy_twin(tgt, direction, device):
    d = np.array(direction)
    pn = trace_rays(tgt, d, LAM / 5, method="numpy")
    for precision, tol in (("double", 1e-9), ("single", 2e-3)):
        if precision == "double" and not device.fp64:
            continue
        pd = trace_rays(tgt, d, LAM / 5, device=device, precision=precision)
        if precision == "double":
            np.testing.assert_array_equal(pd.ray, pn.ray)
            np.testing.assert_array_equal(pd.bounces, pn.bounces)
            np.testing.assert_allclose(pd.path_m, pn.path_m, atol=1e-12)
            np.testing.assert_allclose(pd.last_hit_m, pn.last_hit_m, atol=1e-12)
        assert np.max(pn.bounces) >= 2  # multiple bounces were exercised
        freqs = np.array([9.5e9, 10e9, 10.5e9])
        sn, sd = pn.total(freqs), pd.total(freqs)
        assert np.linalg.norm(sd - sn) / np.linalg.norm(sn) < tol, precision


def test_first_hits_match_trimesh(device):
    """On the built-in satellite (3048 facets): the device's BVH traversal finds the same nearest
    facets as trimesh's own ray caster."""
    pytest.importorskip("rtree")
    from trimesh.ray.ray_triangle import RayMeshIntersector

    sat = clisar.Target.builtin()
    d = np.array([0.3, -0.5, 0.8])
    paths = trace_rays(sat, d, 0.08, max_bounces=1, device=device)
    grid = paths.grid
    origins = grid.origins()
    dirs = np.tile(-grid.direction, (grid.n_rays, 1))
    loc, ray, _ = RayMeshIntersector(sat.mesh).intersects_location(origins, dirs, multiple_hits=False)
    assert paths.ray.size > 1000
    missed = np.setxor1d(ray, paths.ray)
    assert missed.size <= 2e-3 * paths.ray.size  # grazing hits on facet edges may differ
    both, i, j = np.intersect1d(paths.ray, ray, return_indices=True)
    close = np.linalg.norm(paths.first_hit_m[i] - loc[j], axis=1) < 1e-6
    assert close.mean() > 0.998


def test_bvh_holds_every_triangle_once_in_nested_boxes():
    tri = np.asarray(clisar.Target.builtin().mesh.triangles)
    bvh = build_bvh(tri)
    assert np.array_equal(np.sort(bvh.order), np.arange(tri.shape[0]))
    assert 1 < bvh.depth < 60
    tol = 1e-12
    for i in range(bvh.n_nodes):
        if bvh.count[i]:
            t = tri[bvh.order[bvh.child[i]:bvh.child[i] + bvh.count[i]]]
            assert np.all(t.min(axis=1) >= bvh.lo[i] - tol) and np.all(t.max(axis=1) <= bvh.hi[i] + tol)
        else:
            for c in (i + 1, bvh.child[i]):
                assert np.all(bvh.lo[c] >= bvh.lo[i] - tol) and np.all(bvh.hi[c] <= bvh.hi[i] + tol)
    assert bvh.count.max() <= 16


def test_hv_basis_is_orthonormal_and_documented():
    d = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0, 0, -1.0], [0.3, -0.4, 0.866]])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    h, v = hv_basis(d)
    np.testing.assert_allclose(np.cross(d, v), h, atol=1e-15)  # (d, v, h) right-handed
    assert np.all(np.abs(h[:, 2]) < 1e-15)  # H parallel to the body's x–y plane
    np.testing.assert_allclose(v[0], [0, 0, -1], atol=1e-15)  # seen from +x: V = −z
    np.testing.assert_allclose(h[2], [0, 1, 0], atol=1e-15)  # on the z axis φ = 0: H = y


def test_frequency_dependence_of_a_plate(device):
    f = np.array([8e9, 10e9, 12e9])
    s = sbr_rcs(plate(0.3), f, np.array([[0, 0, 1.0]]), device=device)
    np.testing.assert_allclose(db(s[0]), 10 * np.log10(4 * math.pi * 0.3 ** 4 * f ** 2 / C ** 2), atol=0.01)


def test_scattering_centres_sum_to_the_amplitude(device):
    tri = square_trihedral(0.3)
    dirs = np.array([[1, 1, 1.0], [1, 0.8, 0.9]])
    want = sbr_rcs(tri, ONE, dirs, device=device)[:, 0]
    centres = sbr_scattering_centres(tri, F_HZ, dirs, device=device)
    k2 = 4 * math.pi / LAM
    for c, w, d in zip(centres, want, dirs / np.linalg.norm(dirs, axis=1, keepdims=True)):
        assert np.sum(c.amplitude * np.exp(1j * k2 * (c.position_m @ d))) == pytest.approx(w, rel=1e-9)
        np.testing.assert_allclose(c.path_m, -2 * c.position_m @ d, atol=1e-12)
    # at boresight the triple bounce comes from the corner
    c = centres[0]
    strong = (c.bounces == 3) & (np.abs(c.amplitude) > 0.01 * np.abs(c.amplitude).max())
    assert np.all(np.linalg.norm(c.position_m[strong], axis=1) < LAM)


@pytest.mark.parametrize("kwargs, match", [
    (dict(polarization="XX"), "polarization"),
    (dict(polarization="hh"), "polarization"),
    (dict(max_bounces=0), "max_bounces"),
    (dict(max_bounces=2.5), "max_bounces"),
    (dict(rays_per_wavelength=0), "rays_per_wavelength"),
    (dict(rays_per_wavelength=float("nan")), "rays_per_wavelength"),
    (dict(method="embree"), "method"),
    (dict(freqs_hz=np.array([-1e9])), "freqs_hz"),
    (dict(freqs_hz=np.array([1e10], np.float32)), "freqs_hz"),
    (dict(directions_body=np.zeros((1, 3))), "directions_body"),
    (dict(directions_body=np.ones(3)), "directions_body"),
])
def test_bad_arguments_are_refused(kwargs, match):
    args = dict(freqs_hz=ONE, directions_body=np.array([[0, 0, 1.0]]), method="numpy")
    args.update(kwargs)
    with pytest.raises((clisar.ClisarValueError, clisar.ClisarTypeError), match=match):
        sbr_rcs(plate(0.1), args.pop("freqs_hz"), args.pop("directions_body"), **args)


def test_point_cloud_target_is_refused():
    cloud = clisar.Target.from_mesh(trimesh.PointCloud(np.random.default_rng(0).standard_normal((10, 3))))
    with pytest.raises(clisar.ClisarValueError, match="target: SBR needs a mesh"):
        sbr_rcs(cloud, ONE, np.array([[0, 0, 1.0]]), method="numpy")
