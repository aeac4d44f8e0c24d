/* Image-wide operations on the STAF fit's per-pixel maps (pipeline/fit/grid.py), compiled
 * with the Eq. 6 kernels: the nearest valid pixel of every pixel and the 4-connected
 * regions of a map. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

/* For every pixel of an h x w grid, the flat index of the nearest pixel (Euclidean
 * distance) where valid is non-zero; -1 everywhere when none is. Exact: per column the
 * nearest valid row, then per row the lower envelope of the parabolas (x - x')^2 + dy(x')^2
 * (Felzenszwalb and Huttenlocher 2012). Ties go to the upper row and the left column.
 * Returns 0, or -1 when out of memory. */
int staf_nearest_valid(int64_t h, int64_t w, const uint8_t *valid, int64_t *nearest)
{
    int64_t *row = malloc(sizeof(int64_t) * (size_t)(h * w)); /* nearest valid row in column */
    int64_t *sites = malloc(sizeof(int64_t) * (size_t)w);
    double *bounds = malloc(sizeof(double) * (size_t)(w + 1));
    if (!row || !sites || !bounds) {
        free(row);
        free(sites);
        free(bounds);
        return -1;
    }
    for (int64_t x = 0; x < w; x++) {
        int64_t last = -1;
        for (int64_t y = 0; y < h; y++) {
            if (valid[y * w + x])
                last = y;
            row[y * w + x] = last;
        }
        last = -1;
        for (int64_t y = h - 1; y >= 0; y--) {
            if (valid[y * w + x])
                last = y;
            int64_t up = row[y * w + x];
            if (last >= 0 && (up < 0 || last - y < y - up))
                row[y * w + x] = last;
        }
    }
    for (int64_t y = 0; y < h; y++) {
        const int64_t *r = row + y * w;
        int64_t k = -1;
        for (int64_t q = 0; q < w; q++) {
            if (r[q] < 0)
                continue;
            double fq = (double)((y - r[q]) * (y - r[q])) + (double)(q * q);
            double s = -INFINITY;
            while (k >= 0) {
                int64_t v = sites[k];
                double fv = (double)((y - r[v]) * (y - r[v])) + (double)(v * v);
                s = (fq - fv) / (double)(2 * (q - v));
                if (s > bounds[k])
                    break;
                k--;
            }
            k++;
            sites[k] = q;
            bounds[k] = k == 0 ? -INFINITY : s;
        }
        if (k < 0) { /* no valid pixel in any column */
            for (int64_t x = 0; x < w; x++)
                nearest[y * w + x] = -1;
            continue;
        }
        int64_t n_sites = k + 1;
        k = 0;
        for (int64_t x = 0; x < w; x++) {
            while (k + 1 < n_sites && bounds[k + 1] < (double)x)
                k++;
            nearest[y * w + x] = r[sites[k]] * w + sites[k];
        }
    }
    free(row);
    free(sites);
    free(bounds);
    return 0;
}

static int64_t find_root(int64_t *parent, int64_t i)
{
    while (parent[i] != i) {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    return i;
}

/* The 4-connected regions of an h x w grid whose links are right (h, w - 1): pixel to its
 * right neighbour, and down (h - 1, w): pixel to the one below. labels (h * w): 0, 1, ...
 * in the order of each region's first pixel (flat index). Returns the number of regions,
 * or -1 when out of memory. */
int64_t staf_regions(int64_t h, int64_t w, const uint8_t *right, const uint8_t *down,
                     int64_t *labels)
{
    int64_t n = h * w;
    int64_t *parent = malloc(sizeof(int64_t) * (size_t)(n > 0 ? n : 1));
    if (!parent)
        return -1;
    for (int64_t i = 0; i < n; i++)
        parent[i] = i;
    for (int64_t y = 0; y < h; y++)
        for (int64_t x = 0; x < w; x++) {
            int64_t i = y * w + x;
            if (x + 1 < w && right[y * (w - 1) + x]) {
                int64_t a = find_root(parent, i), b = find_root(parent, i + 1);
                if (a != b)
                    parent[a > b ? a : b] = a < b ? a : b;
            }
            if (y + 1 < h && down[y * w + x]) {
                int64_t a = find_root(parent, i), b = find_root(parent, i + w);
                if (a != b)
                    parent[a > b ? a : b] = a < b ? a : b;
            }
        }
    /* Each root is its region's smallest index, so regions are numbered as first seen. */
    int64_t count = 0;
    for (int64_t i = 0; i < n; i++) {
        int64_t root = find_root(parent, i);
        labels[i] = root == i ? count++ : labels[root];
    }
    free(parent);
    return count;
}
