#include "instance.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

Instance *instance_new(const char *name, const char *token, LogFn log, void *env, int logging_on) {
    if (token && strcmp(token, INSTANTIATION_TOKEN) != 0) {
        if (log) log(env, name ? name : "", StatusError, "logError",
                     "instantiation token does not match this FMU's " INSTANTIATION_TOKEN);
        return NULL;
    }
    Instance *inst = (Instance *)calloc(1, sizeof(Instance));
    if (!inst) return NULL;
    const char *nm = name ? name : MODEL_IDENTIFIER_STR;
    inst->name = (char *)malloc(strlen(nm) + 1);
    if (!inst->name) { free(inst); return NULL; }
    strcpy(inst->name, nm);
    inst->log = log;
    inst->env = env;
    inst->logging_on = logging_on;
    inst->mode = ModeInstantiated;
    model_set_start_values(&inst->md);
    return inst;
}

void instance_free(Instance *inst) {
    if (!inst) return;
    free(inst->name);
    free(inst);
}

void instance_log(Instance *inst, Status status, const char *category, const char *fmt, ...) {
    if (!inst || !inst->log) return;
    if (status == StatusOK && !inst->logging_on) return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    inst->log(inst->env, inst->name, status, category, buf);
}

int instance_allowed(Instance *inst, const char *function, int modes) {
    if (!inst) return 0;
    if (inst->mode & modes) return 1;
    instance_log(inst, StatusError, "logStatusError", "%s: Illegal call sequence (mode %d)", function,
                 (int)inst->mode);
    return 0;
}

Status instance_enter_initialization(Instance *inst, double start_time_s) {
    if (!instance_allowed(inst, "EnterInitializationMode", ModeInstantiated)) return StatusError;
    inst->start_time_s = start_time_s;
    inst->time_s = start_time_s;
    P(&inst->md, time) = start_time_s;
    inst->mode = ModeInitialization;
    return StatusOK;
}

Status instance_exit_initialization(Instance *inst) {
    if (!instance_allowed(inst, "ExitInitializationMode", ModeInitialization)) return StatusError;
    char msg[256];
    if (model_initialize(&inst->md, msg, sizeof(msg)) != 0) {
        instance_log(inst, StatusError, "logStatusError", "ExitInitializationMode: %s", msg);
        inst->mode = ModeError;
        return StatusError;
    }
    inst->mode = ModeStep;
    return StatusOK;
}

Status instance_do_step(Instance *inst, double current_s, double h_s) {
    if (!instance_allowed(inst, "DoStep", ModeStep)) return StatusError;
    if (!(h_s > 0.0) || !isfinite(h_s)) {
        instance_log(inst, StatusError, "logStatusError", "DoStep: communication step %g s must be > 0", h_s);
        return StatusError;
    }
    const double tol = 1e-9 * fmax(1.0, fabs(inst->time_s));
    if (fabs(current_s - inst->time_s) > tol) {
        instance_log(inst, StatusError, "logStatusError",
                     "DoStep: currentCommunicationPoint %.17g s differs from the FMU time %.17g s",
                     current_s, inst->time_s);
        return StatusError;
    }
    char msg[256];
    if (model_do_step(&inst->md, h_s, msg, sizeof(msg)) != 0) {
        instance_log(inst, StatusError, "logStatusError", "DoStep at t = %g s: %s", current_s, msg);
        inst->mode = ModeError;
        return StatusError;
    }
    /* the master's time plus the step, never a running sum of our own */
    inst->time_s = current_s + h_s;
    P(&inst->md, time) = inst->time_s;
    return StatusOK;
}

Status instance_terminate(Instance *inst) {
    if (!instance_allowed(inst, "Terminate", ModeStep | ModeError)) return StatusError;
    inst->mode = ModeTerminated;
    return StatusOK;
}

Status instance_reset(Instance *inst) {
    if (!instance_allowed(inst, "Reset", ANY_MODE)) return StatusError;
    model_set_start_values(&inst->md);
    inst->time_s = inst->start_time_s = 0.0;
    inst->mode = ModeInstantiated;
    return StatusOK;
}

static int check_vr(Instance *inst, const char *function, unsigned int vr, int first, int count) {
    if ((int)vr >= first && (int)vr < first + count) return 1;
    instance_log(inst, StatusError, "logStatusError", "%s: value reference %u is not a variable of this type",
                 function, vr);
    return 0;
}

Status instance_get_real(Instance *inst, const unsigned int *vr, size_t n, double *value) {
    if (!instance_allowed(inst, "GetReal", ANY_MODE & ~ModeError)) return StatusError;
    for (size_t i = 0; i < n; i++) {
        if (!check_vr(inst, "GetReal", vr[i], 0, N_REAL)) return StatusError;
        value[i] = inst->md.r[vr[i]];
    }
    return StatusOK;
}

Status instance_set_real(Instance *inst, const unsigned int *vr, size_t n, const double *value) {
    if (!instance_allowed(inst, "SetReal", ModeInstantiated | ModeInitialization | ModeStep)) return StatusError;
    int inputs_touched = 0;
    for (size_t i = 0; i < n; i++) {
        if (!check_vr(inst, "SetReal", vr[i], 0, N_REAL)) return StatusError;
        const int c = REAL_CAUSALITY[vr[i]];
        if (c == CAUSALITY_INPUT) {
            inputs_touched = 1;
        } else if (c == CAUSALITY_PARAMETER) {
            if (inst->mode == ModeStep) {
                instance_log(inst, StatusError, "logStatusError",
                             "SetReal: %s is a fixed parameter and cannot change after initialization",
                             VARIABLE_NAMES[vr[i]]);
                return StatusError;
            }
        } else {
            instance_log(inst, StatusError, "logStatusError", "SetReal: %s is not settable",
                         VARIABLE_NAMES[vr[i]]);
            return StatusError;
        }
        inst->md.r[vr[i]] = value[i];
    }
    if (inputs_touched && inst->mode == ModeStep) model_inputs_changed(&inst->md);
    return StatusOK;
}

Status instance_get_int(Instance *inst, const unsigned int *vr, size_t n, int32_t *value) {
    if (!instance_allowed(inst, "GetInteger", ANY_MODE & ~ModeError)) return StatusError;
    for (size_t i = 0; i < n; i++) {
        if (!check_vr(inst, "GetInteger", vr[i], FIRST_INTEGER, N_INTEGER)) return StatusError;
        value[i] = inst->md.ints[vr[i] - FIRST_INTEGER];
    }
    return StatusOK;
}

Status instance_get_bool(Instance *inst, const unsigned int *vr, size_t n, int *value) {
    if (!instance_allowed(inst, "GetBoolean", ANY_MODE & ~ModeError)) return StatusError;
    for (size_t i = 0; i < n; i++) {
        if (!check_vr(inst, "GetBoolean", vr[i], vr_gravity_on, 1)) return StatusError;
        value[i] = inst->md.gravity_on;
    }
    return StatusOK;
}

Status instance_set_bool(Instance *inst, const unsigned int *vr, size_t n, const int *value) {
    if (!instance_allowed(inst, "SetBoolean", ModeInstantiated | ModeInitialization)) return StatusError;
    for (size_t i = 0; i < n; i++) {
        if (!check_vr(inst, "SetBoolean", vr[i], vr_gravity_on, 1)) return StatusError;
        inst->md.gravity_on = value[i] ? 1 : 0;
    }
    return StatusOK;
}

Status instance_get_state(Instance *inst, void **state) {
    if (!instance_allowed(inst, "GetFMUState", ANY_MODE & ~ModeError)) return StatusError;
    InstanceState *s = (InstanceState *)(*state ? *state : calloc(1, sizeof(InstanceState)));
    if (!s) return StatusFatal;
    s->magic = STATE_MAGIC;
    s->mode = inst->mode;
    s->start_time_s = inst->start_time_s;
    s->time_s = inst->time_s;
    s->md = inst->md;
    *state = s;
    return StatusOK;
}

Status instance_set_state(Instance *inst, const void *state) {
    if (!instance_allowed(inst, "SetFMUState", ANY_MODE)) return StatusError;
    const InstanceState *s = (const InstanceState *)state;
    if (!s || s->magic != STATE_MAGIC) {
        instance_log(inst, StatusError, "logStatusError", "SetFMUState: not a state of this FMU");
        return StatusError;
    }
    inst->mode = s->mode;
    inst->start_time_s = s->start_time_s;
    inst->time_s = s->time_s;
    inst->md = s->md;
    return StatusOK;
}

Status instance_free_state(Instance *inst, void **state) {
    (void)inst;
    if (state && *state) {
        free(*state);
        *state = NULL;
    }
    return StatusOK;
}

size_t instance_serialized_size(void) { return sizeof(InstanceState); }

Status instance_serialize(Instance *inst, const void *state, unsigned char *bytes, size_t size) {
    if (size < sizeof(InstanceState) || !state) {
        instance_log(inst, StatusError, "logStatusError", "SerializeFMUState: buffer of %zu bytes, need %zu",
                     size, sizeof(InstanceState));
        return StatusError;
    }
    memcpy(bytes, state, sizeof(InstanceState));
    return StatusOK;
}

Status instance_deserialize(Instance *inst, const unsigned char *bytes, size_t size, void **state) {
    InstanceState tmp;
    if (size != sizeof(InstanceState)) {
        instance_log(inst, StatusError, "logStatusError", "DeserializeFMUState: %zu bytes, expected %zu", size,
                     sizeof(InstanceState));
        return StatusError;
    }
    memcpy(&tmp, bytes, sizeof(tmp));
    if (tmp.magic != STATE_MAGIC) {
        instance_log(inst, StatusError, "logStatusError", "DeserializeFMUState: not a state of this FMU");
        return StatusError;
    }
    InstanceState *s = (InstanceState *)(*state ? *state : malloc(sizeof(InstanceState)));
    if (!s) return StatusFatal;
    *s = tmp;
    *state = s;
    return StatusOK;
}
