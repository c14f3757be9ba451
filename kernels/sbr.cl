/* Shooting and bouncing rays off a PEC mesh (clisar/sbr.py has the derivation and the NumPy twin).
 *
 * Defines expected (set by clisar/sbr.py):
 *   REAL_DOUBLE  1: double arithmetic and output; 0: float.
 *
 * One work-item per ray: ray = offset + get_global_id(0) of the grid (nx across h, index j nx + i),
 * launched from o = (x0 + (i + 1/2) dx) h + (y0 + (j + 1/2) dy) v + R d along -d, traced through a
 * BVH (stack-based, nearer child first) up to max_bounces hits. Inputs:
 *   tris[t]   12 reals: v0 (3), e1 (3), e2 (3), unit normal (3), in the BVH's leaf order
 *   boxes[i]  6 reals: lo (3), hi (3) of node i
 *   links[i]  4 ints: child (second child of an inner node; first triangle of a leaf), count
 *             (0: inner node, first child i + 1), split axis, unused
 *   frame     14 reals: d (3), h (3), v (3), R, x0, y0, dx, dy
 * Output out[ray] (14 reals): L, P.dS for (receive, transmit) = HH, HV... as [r][t] row-major (4),
 * g_u, g_w, bounces (0: the ray missed), first hit (3), last hit (3). At a hit the normal is
 * turned to face the ray; k' = M k, E' = -M E, u' = M u, w' = M w with M x = x - 2 (x.n) n.
 */
#if REAL_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#endif
#include "real.h"

#if REAL_DOUBLE
typedef double3 real3;
#define EDGE 1e-9
#else
typedef float3 real3;
#define EDGE 1e-5f
#endif
#define STACK 64
#define RECORD 14

inline real3 load3(__global const real *p) { return (real3)(p[0], p[1], p[2]); }

inline real3 mirror(real3 x, real3 n) { return x - 2 * dot(x, n) * n; }

/* Moller-Trumbore: the distance to triangle tr along d from o, or tmax when it is not hit in (eps, tmax) */
inline real hit_triangle(real3 o, real3 d, __global const real *tr, real eps, real tmax)
{
    const real3 e1 = load3(tr + 3), e2 = load3(tr + 6);
    const real3 pv = cross(d, e2);
    const real det = dot(e1, pv);
    if (det == 0)
        return tmax;
    const real inv = 1 / det;
    const real3 tv = o - load3(tr);
    const real u = dot(tv, pv) * inv;
    if (!(u >= -EDGE && u <= 1 + EDGE))
        return tmax;
    const real3 qv = cross(tv, e1);
    const real v = dot(d, qv) * inv;
    if (!(v >= -EDGE && u + v <= 1 + EDGE))
        return tmax;
    const real t = dot(e2, qv) * inv;
    return (t > eps && t < tmax) ? t : tmax;
}

/* the entry distance of the ray into box i (slab test), or INFINITY when it misses before tmax */
inline real enter_box(real3 o, real3 inv, __global const real *box, real tmax)
{
    const real3 t0 = (load3(box) - o) * inv, t1 = (load3(box + 3) - o) * inv;
    const real3 lo = fmin(t0, t1), hi = fmax(t0, t1);
    const real tin = fmax(fmax(lo.x, lo.y), fmax(lo.z, (real)0));
    const real tout = fmin(fmin(hi.x, hi.y), fmin(hi.z, tmax));
    return tin <= tout ? tin : (real)INFINITY;
}

/* the nearest triangle along d from o beyond eps, skipping triangle skip; -1 when none */
inline int nearest(real3 o, real3 d, __global const real *tris, __global const real *boxes,
                   __global const int *links, int skip, real eps, real *t_hit)
{
    const real3 inv = 1 / d;
    real tbest = (real)INFINITY;
    int best = -1;
    int stack[STACK];
    int sp = 0;
    int node = 0;
    if (!(enter_box(o, inv, boxes, tbest) < INFINITY))
        return -1;
    for (;;) {
        const int4 ln = vload4(node, links);
        if (ln.y > 0) {
            for (int t = ln.x; t < ln.x + ln.y; ++t) {
                if (t == skip)
                    continue;
                const real th = hit_triangle(o, d, tris + 12 * t, eps, tbest);
                if (th < tbest) {
                    tbest = th;
                    best = t;
                }
            }
        } else {
            int a = node + 1, b = ln.x;
            real ta = enter_box(o, inv, boxes + 6 * a, tbest), tb = enter_box(o, inv, boxes + 6 * b, tbest);
            if (tb < ta) {
                const int s = a; a = b; b = s;
                const real r = ta; ta = tb; tb = r;
            }
            if (ta < INFINITY) {
                if (tb < INFINITY && sp < STACK)
                    stack[sp++] = b;
                node = a;
                continue;
            }
        }
        /* pop the next box still nearer than the best hit */
        int next = -1;
        while (sp > 0) {
            const int c = stack[--sp];
            if (enter_box(o, inv, boxes + 6 * c, tbest) < INFINITY) {
                next = c;
                break;
            }
        }
        if (next < 0)
            break;
        node = next;
    }
    *t_hit = tbest;
    return best;
}

__kernel void sbr_trace(__global const real *tris, __global const real *boxes, __global const int *links,
                        __global const real *frame, __global real *out, const int nx, const int offset,
                        const int n_rays, const int max_bounces, const real eps)
{
    const int g = get_global_id(0);
    if (g >= n_rays)
        return;
    const int ray = offset + g;
    const real3 dr = load3(frame), hb = load3(frame + 3), vb = load3(frame + 6);
    const real launch = frame[9], dx = frame[12], dy = frame[13];
    const real x = frame[10] + ((ray % nx) + (real)0.5) * dx, y = frame[11] + ((ray / nx) + (real)0.5) * dy;
    real3 o = x * hb + y * vb + launch * dr;
    real3 k = -dr, eh = hb, ev = vb, u = dx * hb, w = dy * vb;
    real s = -launch;
    int skip = -1, bounces = 0;
    real3 first = (real3)(0, 0, 0);
    /* the state at the last hit: arrival direction, normal, fields, tube vectors, path, point */
    real3 lk = k, ln = k, leh = eh, lev = ev, lu = u, lw = w, lp = o;
    real ls = 0;
    for (int b = 0; b < max_bounces; ++b) {
        real t;
        const int tri = nearest(o, k, tris, boxes, links, skip, eps, &t);
        if (tri < 0)
            break;
        const real3 p = o + t * k;
        real3 n = load3(tris + 12 * tri + 9);
        if (dot(k, n) > 0)
            n = -n;
        s += t;
        if (b == 0)
            first = p;
        bounces = b + 1;
        lk = k; ln = n; leh = eh; lev = ev; lu = u; lw = w; lp = p; ls = s;
        k = mirror(k, n);
        eh = -mirror(eh, n);
        ev = -mirror(ev, n);
        u = mirror(u, n);
        w = mirror(w, n);
        o = p;
        skip = tri;
    }
    __global real *r = out + (long)RECORD * g;
    if (bounces == 0) {
        for (int i = 0; i < RECORD; ++i)
            r[i] = 0;
        return;
    }
    const real kn = dot(lk, ln);
    const real area = dx * dy / fabs(kn);
    const real nh = dot(ln, leh), nv = dot(ln, lev);
    const real kh = dot(lk, hb), kv = dot(lk, vb);
    r[0] = ls - dot(lp, dr);
    r[1] = (kh * nh - dot(leh, hb) * kn) * area; /* receive H, transmit H */
    r[2] = (kh * nv - dot(lev, hb) * kn) * area; /* receive H, transmit V */
    r[3] = (kv * nh - dot(leh, vb) * kn) * area; /* receive V, transmit H */
    r[4] = (kv * nv - dot(lev, vb) * kn) * area; /* receive V, transmit V */
    const real3 q = dr - lk;
    r[5] = (real)0.5 * dot(q, lu - (dot(lu, ln) / kn) * lk);
    r[6] = (real)0.5 * dot(q, lw - (dot(lw, ln) / kn) * lk);
    r[7] = (real)bounces;
    r[8] = first.x; r[9] = first.y; r[10] = first.z;
    r[11] = lp.x; r[12] = lp.y; r[13] = lp.z;
}
