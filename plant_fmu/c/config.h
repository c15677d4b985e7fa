/* flexarm: model configuration (Reference-FMU style). The value references
 * and start values come from plant_fmu/variables.py through the generated
 * header variables.h. */
#ifndef FLEXARM_CONFIG_H
#define FLEXARM_CONFIG_H

#include <stddef.h>
#include <stdint.h>

#include "variables.h"
#include "rodas4.h"

#define N_STATES 8
#define FIRST_STATE vr_theta1

typedef struct {
    double r[N_REAL];          /* every Real variable, indexed by value reference */
    int gravity_on;            /* Boolean parameter */
    int32_t ints[N_INTEGER];   /* Integer outputs, index = vr - FIRST_INTEGER */
    Rodas4 solver;
    double last_inputs[4];     /* i1, i2, d_theta1, d_omega1 of the last step */
    int has_last;              /* 0 before the first step */
} ModelData;

#define P(md, name) ((md)->r[vr_##name])

/* model.c */
void model_set_start_values(ModelData *md);
/* Copies *_start into the states, zeroes the integrals, computes outputs.
 * Returns 0, or -1 with msg filled if a parameter is out of range. */
int model_initialize(ModelData *md, char *msg, size_t msg_len);
/* Advances the states by h_s with inputs held; returns 0, or -1 with msg. */
int model_do_step(ModelData *md, double h_s, char *msg, size_t msg_len);
/* Recomputes the outputs that follow the inputs directly (torques, powers). */
void model_inputs_changed(ModelData *md);

#endif
