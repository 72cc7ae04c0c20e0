"""Brute-force reference for cloth collision tests: do any two triangles of a cloth intersect?

Every pair of triangles that share no vertex is tested edge against triangle, both ways (an intersection of two
triangles always puts an edge of one through the other), by the Möller-Trumbore segment-triangle test in float64.
Triangles that share a vertex are adjacent in the mesh and are not tested (their springs keep them apart).
``intersecting_edge_triangle_pairs`` counts the other way, as the ``cloth_intersections`` stat defines it: each unique
edge against each triangle that shares no vertex with it.
"""

import numpy as np


def segments_hit_triangles(p, q, a, b, c) -> np.ndarray:
    """For rows k: does segment p_k q_k meet triangle a_k b_k c_k (closed, float64)?"""
    d = q - p
    e1, e2 = b - a, c - a
    s = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, s)
    ok = np.abs(det) > 1e-18
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    r = p - a
    u = np.einsum("ij,ij->i", r, s) * inv
    qv = np.cross(r, e1)
    v = np.einsum("ij,ij->i", d, qv) * inv
    t = np.einsum("ij,ij->i", e2, qv) * inv
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)


def intersecting_pairs(x: np.ndarray, tri: np.ndarray, chunk: int = 200_000) -> np.ndarray:
    """Pairs (i, j), i < j, of triangles sharing no vertex that intersect: shape (K, 2)."""
    x = np.asarray(x, np.float64)
    tri = np.asarray(tri)
    i, j = np.triu_indices(len(tri), 1)
    shared = (tri[i][:, :, None] == tri[j][:, None, :]).any((1, 2))
    i, j = i[~shared], j[~shared]
    # boxes first: only pairs whose bounding boxes overlap can intersect
    lo, hi = x[tri].min(1), x[tri].max(1)
    overlap = np.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=1)
    i, j = i[overlap], j[overlap]
    hits = np.zeros(len(i), bool)
    for start in range(0, len(i), chunk):
        ii, jj = i[start : start + chunk], j[start : start + chunk]
        hit = np.zeros(len(ii), bool)
        for first, second in ((ii, jj), (jj, ii)):
            a, b, c = (x[tri[second][:, k]] for k in range(3))
            for k0, k1 in ((0, 1), (1, 2), (2, 0)):
                hit |= segments_hit_triangles(x[tri[first][:, k0]], x[tri[first][:, k1]], a, b, c)
        hits[start : start + chunk] = hit
    return np.stack([i[hits], j[hits]], 1)


def unique_edges(tri: np.ndarray) -> np.ndarray:
    """The unique undirected edges (E, 2) of triangles (T, 3), lower vertex first."""
    tri = np.asarray(tri)
    return np.unique(np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1), axis=0)


def intersecting_edge_triangle_pairs(x: np.ndarray, tri: np.ndarray, chunk: int = 200_000) -> np.ndarray:
    """Pairs (e, t) of a unique edge (``unique_edges`` order) and a triangle sharing no vertex, whose segment meets
    the closed triangle (the same float64 test as ``intersecting_pairs``): shape (K, 2). Each edge is tested against
    every triangle whose bounding box overlaps the edge's."""
    x = np.asarray(x, np.float64)
    tri = np.asarray(tri)
    edges = unique_edges(tri)
    lo_e, hi_e = np.minimum(x[edges[:, 0]], x[edges[:, 1]]), np.maximum(x[edges[:, 0]], x[edges[:, 1]])
    lo_t, hi_t = x[tri].min(1), x[tri].max(1)
    found = []
    # per block of edges, every triangle: E x T pairs filtered by their boxes
    rows = max(1, chunk // max(len(tri), 1))
    for start in range(0, len(edges), rows):
        e = np.arange(start, min(start + rows, len(edges)))
        ee, tt = np.repeat(e, len(tri)), np.tile(np.arange(len(tri)), len(e))
        keep = np.all((lo_e[ee] <= hi_t[tt]) & (lo_t[tt] <= hi_e[ee]), axis=1)
        ee, tt = ee[keep], tt[keep]
        shared = (edges[ee][:, :, None] == tri[tt][:, None, :]).any((1, 2))
        ee, tt = ee[~shared], tt[~shared]
        a, b, c = (x[tri[tt][:, k]] for k in range(3))
        hit = segments_hit_triangles(x[edges[ee, 0]], x[edges[ee, 1]], a, b, c)
        found.append(np.stack([ee[hit], tt[hit]], 1))
    return np.concatenate(found) if found else np.zeros((0, 2), np.int64)
