/* Robot.pd_control of envs/robot.py as one C call: the same operations on the same doubles
   in the same order, so that its results are bit for bit those of the Python loop. Compile
   without -ffast-math and with -ffp-contract=off (envs/compiled.py): a fused multiply-add
   would round KP * error - KD * qd once where numpy rounds three times. */

#include <math.h>

#include "compiled.h"

/* numpy's np.minimum(np.maximum(x, low), high): a NaN stays NaN. */
static double clip(double x, double low, double high) {
    x = x < low ? low : x;
    return x > high ? high : x;
}

/* Robot.apply_torques: a motor's rate is written only when its torque's sign changed. */
static void apply_torques(const drs_chipmunk *chipmunk, const drs_pd_params *params,
                          drs_robot *robot, const double *torque) {
    for (int joint = 0; joint < DRS_NUM_JOINTS; joint++) {
        signed char positive = torque[joint] >= 0.0;
        if (positive != robot->torque_positive[joint]) {
            chipmunk->motor_set_rate(robot->motors[joint], params->motor_rate[positive][joint]);
            robot->torque_positive[joint] = positive;
        }
        chipmunk->constraint_set_max_force(robot->motors[joint], fabs(torque[joint]));
    }
}

/* Robot.read_joints: a hip is upper leg minus body, a knee upper minus lower leg (the
   nonzero terms of JOINT_MATRIX), then algorithm 2's velocity clip
   (Robot._clip_joint_velocities). */
static void read_joints(const drs_chipmunk *chipmunk, const drs_pd_params *params,
                        drs_robot *robot, double *q, double *qd) {
    double angle[DRS_NUM_LINKS], angular_velocity[DRS_NUM_LINKS];
    for (int link = 0; link < DRS_NUM_LINKS; link++) {
        angle[link] = chipmunk->body_get_angle(robot->links[link]);
        angular_velocity[link] = chipmunk->body_get_angular_velocity(robot->links[link]);
    }
    int too_fast = 0;
    for (int leg = 0; leg < DRS_NUM_JOINTS / 2; leg++) {
        int hip = 2 * leg, knee = hip + 1, upper = 1 + 2 * leg, lower = upper + 1;
        q[hip] = angle[upper] - angle[0];
        q[knee] = angle[upper] - angle[lower];
        qd[hip] = angular_velocity[upper] - angular_velocity[0];
        qd[knee] = angular_velocity[upper] - angular_velocity[lower];
        too_fast |= fabs(qd[hip]) > params->speed_limit[hip];
        too_fast |= fabs(qd[knee]) > params->speed_limit[knee];
    }
    if (!too_fast) {
        return;
    }
    for (int leg = 0; leg < DRS_NUM_JOINTS / 2; leg++) {
        int hip = 2 * leg, knee = hip + 1, upper = 1 + 2 * leg, lower = upper + 1;
        double hip_clipped = clip(qd[hip], -params->speed_limit[hip], params->speed_limit[hip]);
        double knee_clipped = clip(qd[knee], -params->speed_limit[knee], params->speed_limit[knee]);
        if (hip_clipped != qd[hip] || knee_clipped != qd[knee]) {
            double upper_w = angular_velocity[0] + hip_clipped;
            chipmunk->body_set_angular_velocity(robot->links[upper], upper_w);
            chipmunk->body_set_angular_velocity(robot->links[lower], upper_w - knee_clipped);
        }
        qd[hip] = hip_clipped;
        qd[knee] = knee_clipped;
    }
}

void drs_pd_control(const drs_chipmunk *chipmunk, const drs_pd_params *params, drs_robot *robot,
                    const double *targets, const double *q_in, const double *qd_in, double *q,
                    double *qd, double *torques, double *errors) {
    for (int joint = 0; joint < DRS_NUM_JOINTS; joint++) {
        q[joint] = q_in[joint];
        qd[joint] = qd_in[joint];
    }
    for (int tick = 0; tick < params->ticks; tick++) {
        double *error = errors + tick * DRS_NUM_JOINTS, *torque = torques + tick * DRS_NUM_JOINTS;
        for (int joint = 0; joint < DRS_NUM_JOINTS; joint++) {
            error[joint] = targets[joint] - q[joint];
            double raw = params->kp[joint] * error[joint] - params->kd[joint] * qd[joint];
            torque[joint] = clip(raw, -params->torque_limit, params->torque_limit);
        }
        apply_torques(chipmunk, params, robot, torque);
        for (int substep = 0; substep < params->substeps; substep++) {
            chipmunk->space_step(robot->space, params->substep_dt);
        }
        read_joints(chipmunk, params, robot, q, qd);
    }
}

int drs_struct_sizes(int which) {
    switch (which) {
        case 0: return (int)sizeof(drs_chipmunk);
        case 1: return (int)sizeof(drs_pd_params);
        case 2: return (int)sizeof(drs_robot);
        case 3: return (int)sizeof(drs_terrain);
        default: return -1;
    }
}
