/* envs/terrain.py's cast_rays and QuadrupedWalker.lidar_rays as one C call: the same
   operations on the same doubles in the same order, so that its distances are bit for bit
   those of the Python code. Both write every 2-vector product out (a0 * b0 + a1 * b1) and
   neither leaves one to BLAS, whose kernels differ between CPUs; compiled without
   contraction into fused multiply-adds (envs/compiled.py). */

#include "compiled.h"

/* Python's bisect.bisect_left and bisect.bisect_right on a sorted array. */
static int bisect_left(const double *sorted, int count, double value) {
    int low = 0, high = count;
    while (low < high) {
        int middle = (low + high) / 2;
        if (sorted[middle] < value) low = middle + 1;
        else high = middle;
    }
    return low;
}

static int bisect_right(const double *sorted, int count, double value) {
    int low = 0, high = count;
    while (low < high) {
        int middle = (low + high) / 2;
        if (value < sorted[middle]) high = middle;
        else low = middle + 1;
    }
    return low;
}

/* numpy's minimum and min reduction: a NaN wins. */
static double nan_min(double a, double b) { return (a != a || a < b) ? a : b; }

void drs_lidar(const drs_terrain *terrain, int rays, const double *origins_local,
               const double *directions_local, double cos_angle, double sin_angle,
               double x, double y, double max_range, double *origins, double *directions,
               double *distances) {
    double ray_x_min = 0.0, ray_x_max = 0.0;
    for (int ray = 0; ray < rays; ray++) {
        const double *o = origins_local + 2 * ray, *d = directions_local + 2 * ray;
        origins[2 * ray] = o[0] * cos_angle - o[1] * sin_angle + x;
        origins[2 * ray + 1] = o[0] * sin_angle + o[1] * cos_angle + y;
        directions[2 * ray] = d[0] * cos_angle - d[1] * sin_angle;
        directions[2 * ray + 1] = d[0] * sin_angle + d[1] * cos_angle;
        double start = origins[2 * ray], end = start + max_range * directions[2 * ray];
        double low = start < end ? start : end, high = start < end ? end : start;
        if (ray == 0 || low < ray_x_min) ray_x_min = low;
        if (ray == 0 || high > ray_x_max) ray_x_max = high;
    }
    int first = bisect_left(terrain->xmin, terrain->count, ray_x_min - terrain->max_segment_width);
    int last = bisect_right(terrain->xmin, terrain->count, ray_x_max);
    const double *columns = terrain->columns;
    const double *px = columns, *py = columns + terrain->count;
    const double *nx = columns + 2 * terrain->count, *ny = columns + 3 * terrain->count;
    const double *point_cross_edge = columns + 4 * terrain->count;
    for (int ray = 0; ray < rays; ray++) {
        double ox = origins[2 * ray], oy = origins[2 * ray + 1];
        double dx = directions[2 * ray], dy = directions[2 * ray + 1];
        double rnx = dy, rny = -dx; /* the ray's normal */
        double origin_cross_ray = ox * rnx + oy * rny;
        double nearest = max_range;
        for (int segment = first; segment < last; segment++) {
            double denominator = dx * nx[segment] + dy * ny[segment];
            if (denominator == 0.0) denominator = 1e-300; /* parallel: beyond range */
            double inverse = 1.0 / denominator;
            double t = (point_cross_edge[segment] - (ox * nx[segment] + oy * ny[segment])) * inverse;
            double u = ((rnx * px[segment] + rny * py[segment]) - origin_cross_ray) * inverse;
            if (u < 0.0 || u > 1.0 || t < 0.0) t = max_range;
            nearest = nan_min(nearest, t);
        }
        distances[ray] = nan_min(nearest, max_range);
    }
}
