/* FMI 2.0 co-simulation adapter over instance.c. */
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "instance.h"

#define INST ((Instance *)c)

typedef struct {
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
} Fmi2Env;

static void log_fmi2(void *env, const char *name, Status status, const char *category, const char *message) {
    Fmi2Env *e = (Fmi2Env *)env;
    if (e && e->logger) e->logger(e->env, name, (fmi2Status)status, category, message);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories; (void)categories;
    if (!c) return fmi2Error;
    INST->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation; (void)visible;
    static Fmi2Env none = {NULL, NULL};
    Fmi2Env *env = &none;
    if (functions && functions->logger) {
        /* kept for the life of the instance; freed with it (see fmi2FreeInstance) */
        env = (Fmi2Env *)calloc(1, sizeof(Fmi2Env));
        if (!env) return NULL;
        env->logger = functions->logger;
        env->env = functions->componentEnvironment;
    }
    if (fmuType != fmi2CoSimulation) {
        log_fmi2(env, instanceName, StatusError, "logError", "fmi2Instantiate: this FMU supports co-simulation only");
        if (env != &none) free(env);
        return NULL;
    }
    Instance *inst = instance_new(instanceName, fmuGUID, log_fmi2, env, loggingOn);
    if (!inst && env != &none) free(env);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    Fmi2Env *env = (Fmi2Env *)INST->env;
    if (env && env->logger) free(env);
    instance_free(INST);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (!instance_allowed(INST, "fmi2SetupExperiment", ModeInstantiated)) return fmi2Error;
    INST->start_time_s = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    if (!c) return fmi2Error;
    return (fmi2Status)instance_enter_initialization(INST, INST->start_time_s);
}
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return (fmi2Status)instance_exit_initialization(INST); }
fmi2Status fmi2Terminate(fmi2Component c) { return (fmi2Status)instance_terminate(INST); }
fmi2Status fmi2Reset(fmi2Component c) { return (fmi2Status)instance_reset(INST); }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return (fmi2Status)instance_get_real(INST, vr, nvr, value);
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    return (fmi2Status)instance_get_int(INST, vr, nvr, value);
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    return (fmi2Status)instance_get_bool(INST, vr, nvr, value);
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)value;
    if (nvr == 0) return fmi2OK;
    instance_log(INST, StatusError, "logStatusError", "fmi2GetString: value reference %u is not a String", vr[0]);
    return fmi2Error;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    return (fmi2Status)instance_set_real(INST, vr, nvr, value);
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    (void)value;
    if (nvr == 0) return fmi2OK;
    instance_log(INST, StatusError, "logStatusError", "fmi2SetInteger: value reference %u is not settable", vr[0]);
    return fmi2Error;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    return (fmi2Status)instance_set_bool(INST, vr, nvr, value);
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)value;
    if (nvr == 0) return fmi2OK;
    instance_log(INST, StatusError, "logStatusError", "fmi2SetString: value reference %u is not a String", vr[0]);
    return fmi2Error;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    return (fmi2Status)instance_get_state(INST, state);
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) { return (fmi2Status)instance_set_state(INST, state); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    return (fmi2Status)instance_free_state(INST, state);
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)c; (void)state;
    *size = instance_serialized_size();
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    return (fmi2Status)instance_serialize(INST, state, (unsigned char *)bytes, size);
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    return (fmi2Status)instance_deserialize(INST, (const unsigned char *)bytes, size, state);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    instance_log(INST, StatusError, "logStatusError", "fmi2GetDirectionalDerivative is not provided");
    return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    instance_log(INST, StatusError, "logStatusError", "fmi2SetRealInputDerivatives: inputs are held constant");
    return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    instance_log(INST, StatusError, "logStatusError", "fmi2GetRealOutputDerivatives is not provided");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    return (fmi2Status)instance_do_step(INST, currentCommunicationPoint, communicationStepSize);
}
fmi2Status fmi2CancelStep(fmi2Component c) {
    instance_log(INST, StatusError, "logStatusError", "fmi2CancelStep: steps are never asynchronous");
    return fmi2Error;
}

static fmi2Status no_status(fmi2Component c, const char *fn) {
    instance_log(INST, StatusDiscard, "logStatusDiscard", "%s: steps are never asynchronous", fn);
    return fmi2Discard;
}
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s; (void)value;
    return no_status(c, "fmi2GetStatus");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (s == fmi2LastSuccessfulTime) {
        *value = INST->time_s;
        return fmi2OK;
    }
    return no_status(c, "fmi2GetRealStatus");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value;
    return no_status(c, "fmi2GetIntegerStatus");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    if (s == fmi2Terminated) {
        *value = fmi2False;
        return fmi2OK;
    }
    return no_status(c, "fmi2GetBooleanStatus");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value;
    return no_status(c, "fmi2GetStringStatus");
}
