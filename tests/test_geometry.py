"""Geometry: analytic rest shape, thread topology, symbolic = numeric, distances."""
import math

import casadi as ca
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from modarm.physics import c3, contact, measure, topology
from modarm.physics.arrangements import mirror_vertex


class g:  # the names these tests use, from the modules that hold them now
    RestShape, THREAD_INDEX, STRUT_INDEX = topology.RestShape, topology.THREAD_INDEX, topology.STRUT_INDEX
    VERTEX_INDEX, VERTEX_NAMES, THREADS, STRUTS = (topology.VERTEX_INDEX, topology.VERTEX_NAMES,
                                                   topology.THREADS, topology.STRUTS)
    thread_graph, shift = staticmethod(topology.thread_graph), staticmethod(topology.shift)
    vertices = staticmethod(c3.vertices)
    min_strut_distance = staticmethod(contact.min_strut_distance)
    segment_distance = staticmethod(contact.segment_distance)
    psi_height_measured = staticmethod(measure.psi_height_measured)


def test_rest_shape_is_the_equal_tension_octahedron():
    rest = g.RestShape(130.0)
    V = g.vertices(rest.q, 130.0)
    lengths = np.linalg.norm(V[g.THREAD_INDEX[:, 0]] - V[g.THREAD_INDEX[:, 1]], axis=1)
    np.testing.assert_allclose(lengths, math.sqrt(6) / 4 * 130.0, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(V[g.STRUT_INDEX[:, 0]] - V[g.STRUT_INDEX[:, 1]], axis=1), 130.0)
    assert abs(rest.thread_length - 79.6084) < 1e-4
    assert abs(rest.height - 112.5833) < 1e-4
    assert abs(g.min_strut_distance(V) - 32.5) < 1e-9
    # the top triangle lies at z = h with side r2
    top = V[[g.VERTEX_INDEX[n] for n in ("A22", "B22", "C22")]]
    np.testing.assert_allclose(top[:, 2], rest.height, atol=1e-12)
    # the six shortest non-thread pairs are the parallel strut ends at L/2
    threads = {frozenset(t) for t in g.THREADS} | {frozenset(s) for s in g.STRUTS}
    others = sorted(np.linalg.norm(V[i] - V[j]) for i in range(12) for j in range(i + 1, 12)
                    if frozenset((g.VERTEX_NAMES[i], g.VERTEX_NAMES[j])) not in threads)
    np.testing.assert_allclose(others[:6], 65.0, rtol=1e-12)
    assert others[6] > 66


def test_thread_graph_topology():
    graph = g.thread_graph()
    assert graph.number_of_nodes() == 12 and graph.number_of_edges() == 24
    assert all(d == 4 for _, d in graph.degree())
    assert graph.nodes["A21"]["layer"] == 2 and graph.nodes["A12"]["layer"] == 3
    edges = {frozenset(e) for e in g.THREADS}
    assert {frozenset(map(mirror_vertex, e)) for e in edges} == edges
    c3 = {frozenset(g.shift(v[0], 1) + v[1:] for v in e) for e in edges}
    assert c3 == edges
    assert sum(1 for _, _, d in graph.edges(data=True) if d["kind"] == "triangle") == 6


def test_symbolic_vertices_match_numeric():
    q = ca.SX.sym("q", 8)
    f = ca.Function("v", [q], [g.vertices(q, 130.0)])
    x = g.RestShape(130.0).q + np.array([3, 0.1, -0.2, -4, 0.05, 0.3, -10, 0.7])
    np.testing.assert_allclose(np.asarray(f(x)), g.vertices(x, 130.0), atol=1e-10)


def test_psi_is_the_rotation_of_the_top_triangle():
    x = g.RestShape(130.0).q.copy()
    x[7] = math.radians(37.0)
    psi, h = g.psi_height_measured(g.vertices(x, 130.0))
    rest_psi, _ = g.psi_height_measured(g.vertices(g.RestShape(130.0).q, 130.0))
    assert abs(math.degrees(psi - rest_psi) - 37.0) < 1e-9
    assert abs(h - x[6]) < 1e-9


points = st.tuples(*[st.floats(-50, 50, allow_nan=False)] * 3).map(np.array)


@settings(max_examples=150, deadline=None)
@given(points, points, points, points)
def test_segment_distance_against_sampling(p1, q1, p2, q2):
    d = g.segment_distance(p1, q1, p2, q2)
    t = np.linspace(0, 1, 201)
    a = p1 + (q1 - p1) * t[:, None]
    b = p2 + (q2 - p2) * t[:, None]
    brute = np.min(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2))
    assert d <= brute + 1e-9
    assert brute - d <= 0.01 * max(1.0, np.linalg.norm(q1 - p1) + np.linalg.norm(q2 - p2))
