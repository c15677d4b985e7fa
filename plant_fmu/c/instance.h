/* FMI-version-independent FMU instance: the state machine, value access by
 * value reference and FMU-state copies. fmi2.c and fmi3.c are thin adapters.
 * Calls in the wrong state are rejected with "Illegal call sequence". */
#ifndef FLEXARM_INSTANCE_H
#define FLEXARM_INSTANCE_H

#include <stddef.h>
#include <stdint.h>

#include "config.h"

/* Same numbering in FMI 2.0 and 3.0 */
typedef enum { StatusOK = 0, StatusWarning = 1, StatusDiscard = 2, StatusError = 3, StatusFatal = 4 } Status;

typedef enum {
    ModeInstantiated = 1 << 0,
    ModeInitialization = 1 << 1,
    ModeStep = 1 << 2,
    ModeTerminated = 1 << 3,
    ModeError = 1 << 4,
} Mode;

#define ANY_MODE (ModeInstantiated | ModeInitialization | ModeStep | ModeTerminated | ModeError)

typedef void (*LogFn)(void *env, const char *instance_name, Status status, const char *category,
                      const char *message);

typedef struct {
    char *name;
    Mode mode;
    LogFn log;
    void *env;
    int logging_on;
    double start_time_s;
    double time_s;
    ModelData md;
} Instance;

Instance *instance_new(const char *name, const char *token, LogFn log, void *env, int logging_on);
void instance_free(Instance *inst);
void instance_log(Instance *inst, Status status, const char *category, const char *fmt, ...);
/* Returns 1 if the call is allowed in the current mode; logs otherwise. */
int instance_allowed(Instance *inst, const char *function, int modes);

Status instance_enter_initialization(Instance *inst, double start_time_s);
Status instance_exit_initialization(Instance *inst);
Status instance_do_step(Instance *inst, double current_s, double h_s);
Status instance_terminate(Instance *inst);
Status instance_reset(Instance *inst);

Status instance_get_real(Instance *inst, const unsigned int *vr, size_t n, double *value);
Status instance_set_real(Instance *inst, const unsigned int *vr, size_t n, const double *value);
Status instance_get_int(Instance *inst, const unsigned int *vr, size_t n, int32_t *value);
Status instance_get_bool(Instance *inst, const unsigned int *vr, size_t n, int *value);
Status instance_set_bool(Instance *inst, const unsigned int *vr, size_t n, const int *value);

/* FMU state: a heap copy of the instance's time, mode and model data. */
typedef struct {
    uint32_t magic;
    Mode mode;
    double start_time_s;
    double time_s;
    ModelData md;
} InstanceState;

#define STATE_MAGIC 0x464c5831u /* "FLX1" */

Status instance_get_state(Instance *inst, void **state);
Status instance_set_state(Instance *inst, const void *state);
Status instance_free_state(Instance *inst, void **state);
size_t instance_serialized_size(void);
Status instance_serialize(Instance *inst, const void *state, unsigned char *bytes, size_t size);
Status instance_deserialize(Instance *inst, const unsigned char *bytes, size_t size, void **state);

#endif
