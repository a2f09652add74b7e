/* The env's compiled loops, the PD ticks of envs/robot.py (envs/pd_loop.c) and the LIDAR of
   envs/terrain.py (envs/lidar.c), declared once for the C compiler and for cffi, which
   reads this file as it is (envs/compiled.py): no preprocessor lines but integer #defines. */

#define DRS_NUM_JOINTS 8
#define DRS_NUM_LINKS 9

/* Chipmunk's functions, taken from pymunk's own cffi library (cpFloat is double). */
typedef struct drs_chipmunk {
    void (*space_step)(void *space, double dt);
    void (*motor_set_rate)(void *motor, double rate);
    void (*constraint_set_max_force)(void *constraint, double max_force);
    double (*body_get_angle)(const void *body);
    double (*body_get_angular_velocity)(const void *body);
    void (*body_set_angular_velocity)(void *body, double angular_velocity);
} drs_chipmunk;

/* The controller's constants, from envs/constants.py through envs/robot.py. */
typedef struct drs_pd_params {
    int ticks;
    int substeps;
    double substep_dt;
    double torque_limit;
    double kp[DRS_NUM_JOINTS];
    double kd[DRS_NUM_JOINTS];
    double speed_limit[DRS_NUM_JOINTS];
    double motor_rate[2][DRS_NUM_JOINTS]; /* [torque >= 0][joint] */
} drs_pd_params;

/* One robot: its space, links (body, then upper and lower leg of legs 0..3), joint motors,
   and the direction each motor's rate was last set for (-1: never set). */
typedef struct drs_robot {
    void *space;
    void *links[DRS_NUM_LINKS];
    void *motors[DRS_NUM_JOINTS];
    signed char torque_positive[DRS_NUM_JOINTS];
} drs_robot;

/* One policy step: params->ticks PD ticks from the joint state (q_in, qd_in); writes the
   state after them (q, qd) and each tick's torques and errors (ticks x DRS_NUM_JOINTS). */
void drs_pd_control(const drs_chipmunk *chipmunk, const drs_pd_params *params, drs_robot *robot,
                    const double *targets, const double *q_in, const double *qd_in, double *q,
                    double *qd, double *torques, double *errors);

/* A terrain's LIDAR segments (envs/terrain.py's Terrain): the sorted min x of each, and
   the five rows of segment_columns, each `count` long (x1, y1, ey, -ex, p1 x e). */
typedef struct drs_terrain {
    int count;
    const double *xmin;
    const double *columns;
    double max_segment_width;
} drs_terrain;

/* The LIDAR of one body pose: `rays` rays from the body-frame origins and directions
   (rays x 2 each), turned by the body's angle (cos_angle, sin_angle) and moved to its
   position; writes the world-frame origins and directions (rays x 2) and the distance
   along each ray to the first segment hit, max_range where nothing is hit. */
void drs_lidar(const drs_terrain *terrain, int rays, const double *origins_local,
               const double *directions_local, double cos_angle, double sin_angle,
               double x, double y, double max_range, double *origins, double *directions,
               double *distances);

/* sizeof of the structs as the compiler laid them out, checked against cffi's. */
int drs_struct_sizes(int which);
