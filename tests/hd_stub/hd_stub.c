/*
 * A stand-in for OpenHaptics' libHD with the same C ABI, for testing teletwin's OpenHaptics
 * backend without a device. It exports the HDAPI calls the backend uses, simulates a Phantom Omni
 * whose stylus follows a known path, runs a 1 kHz scheduler thread that calls the scheduled
 * callbacks, records the forces it is sent, and lets a test inject errors, faults and bad
 * samples through stub_* functions. Constants and types follow SensAble's hdDefines.h 3.0.
 *
 * Built by build.rs into a shared library (and, with -DSTUB_OMIT_SCHEDULE, a variant that lacks
 * hdScheduleAsynchronous, to test symbol errors).
 */
#include <math.h>
#include <pthread.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

typedef unsigned int HDuint;
typedef unsigned char HDboolean;
typedef unsigned long HDulong;
typedef unsigned short HDushort;
typedef int HDint;
typedef double HDdouble;
typedef unsigned int HDerror;
typedef unsigned int HDenum;
typedef const char *HDstring;
typedef unsigned int HHD;
typedef unsigned long HDSchedulerHandle;
typedef unsigned int HDCallbackCode;
typedef HDCallbackCode (*HDSchedulerCallback)(void *pUserData);

typedef struct {
    HDerror errorCode;
    int internalErrorCode;
    HHD hHD;
} HDErrorInfo;

#define HD_SUCCESS 0x0000
#define HD_INVALID_ENUM 0x0100
#define HD_INVALID_OPERATION 0x0102
#define HD_DEVICE_FAULT 0x0300
#define HD_COMM_ERROR 0x0302
#define HD_CURRENT_BUTTONS 0x2000
#define HD_CURRENT_POSITION 0x2050
#define HD_CURRENT_VELOCITY 0x2051
#define HD_CURRENT_JOINT_ANGLES 0x2100
#define HD_CURRENT_GIMBAL_ANGLES 0x2150
#define HD_USABLE_WORKSPACE_DIMENSIONS 0x2551
#define HD_UPDATE_RATE 0x2600
#define HD_NOMINAL_MAX_FORCE 0x2603
#define HD_NOMINAL_MAX_CONTINUOUS_FORCE 0x2604
#define HD_CURRENT_FORCE 0x2700
#define HD_FORCE_OUTPUT 0x4000
#define HD_CALLBACK_DONE 0
#define HD_CALLBACK_CONTINUE 1

#define L1 133.35
#define L2 133.35

static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
static int initialised = 0;
static int force_enabled = 0;
static int in_frame = 0;
static int running = 0;
static pthread_t thread;
static HDSchedulerCallback callbacks[8];
static void *user_data[8];
static int n_callbacks = 0;
static long frames = 0;          /* servo frames run */
static HDErrorInfo pending = {HD_SUCCESS, 0, 0};
static long fault_at_frame = -1; /* report HD_DEVICE_FAULT from this frame on */
static int nan_angles = 0;
static int buttons = 0;
static double last_force[3] = {0, 0, 0};
static double max_force_seen = 0;
static long forces_set = 0;
static long nonzero_while_disabled = 0;

static void set_error(HDerror code, int internal) {
    if (pending.errorCode == HD_SUCCESS) {
        pending.errorCode = code;
        pending.internalErrorCode = internal;
        pending.hHD = 1;
    }
}

/* The simulated operator's path: joint angles at time t (s). */
static void path(double t, double q[3]) {
    q[0] = 0.3 * sin(2.0 * M_PI * 0.5 * t);
    q[1] = 0.4 + 0.2 * sin(2.0 * M_PI * 0.25 * t);
    q[2] = 0.5 + 0.1 * cos(2.0 * M_PI * 0.25 * t);
}

HHD hdInitDevice(HDstring config) {
    (void)config;
    pthread_mutex_lock(&lock);
    initialised = 1;
    pthread_mutex_unlock(&lock);
    return 1;
}
void hdDisableDevice(HHD h) { (void)h; initialised = 0; }
HHD hdGetCurrentDevice(void) { return 1; }
void hdMakeCurrentDevice(HHD h) { (void)h; }
void hdBeginFrame(HHD h) { (void)h; in_frame = 1; }
void hdEndFrame(HHD h) { (void)h; in_frame = 0; }
void hdEnable(HDenum cap) {
    if (cap == HD_FORCE_OUTPUT) force_enabled = 1; else set_error(HD_INVALID_ENUM, 0);
}
void hdDisable(HDenum cap) {
    if (cap == HD_FORCE_OUTPUT) force_enabled = 0; else set_error(HD_INVALID_ENUM, 0);
}
HDboolean hdIsEnabled(HDenum cap) { return cap == HD_FORCE_OUTPUT && force_enabled; }

void hdGetDoublev(HDenum e, HDdouble *p) {
    double t = frames / 1000.0, q[3];
    path(t, q);
    switch (e) {
    case HD_CURRENT_JOINT_ANGLES:
        if (nan_angles) { p[0] = NAN; p[1] = NAN; p[2] = NAN; } else { memcpy(p, q, sizeof q); }
        break;
    case HD_CURRENT_GIMBAL_ANGLES: p[0] = 0.1; p[1] = -0.2; p[2] = 0.3; break;
    case HD_CURRENT_POSITION: {
        double a = L1 * cos(q[1]) + L2 * sin(q[2]);
        p[0] = -a * sin(q[0]);
        p[1] = L1 * sin(q[1]) - L2 * cos(q[2]) + L2;
        p[2] = -L1 + a * cos(q[0]);
        break;
    }
    case HD_CURRENT_VELOCITY: p[0] = p[1] = p[2] = 0; break;
    case HD_NOMINAL_MAX_FORCE: *p = 3.3; break;
    case HD_NOMINAL_MAX_CONTINUOUS_FORCE: *p = 0.88; break;
    case HD_USABLE_WORKSPACE_DIMENSIONS: {
        const double w[6] = {-80, -60, -35, 80, 60, 35};
        memcpy(p, w, sizeof w);
        break;
    }
    case HD_UPDATE_RATE: *p = 1000.0; break;
    default: set_error(HD_INVALID_ENUM, (int)e);
    }
}
void hdGetIntegerv(HDenum e, HDint *p) {
    if (e == HD_CURRENT_BUTTONS) *p = buttons;
    else if (e == HD_UPDATE_RATE) *p = 1000;
    else set_error(HD_INVALID_ENUM, (int)e);
}
void hdSetDoublev(HDenum e, const HDdouble *p) {
    if (e != HD_CURRENT_FORCE) { set_error(HD_INVALID_ENUM, (int)e); return; }
    if (!in_frame) { set_error(HD_INVALID_OPERATION, 0); return; }
    pthread_mutex_lock(&lock);
    memcpy(last_force, p, 3 * sizeof(double));
    double m = sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
    if (m > max_force_seen) max_force_seen = m;
    if (!force_enabled && m > 0) nonzero_while_disabled++;
    forces_set++;
    pthread_mutex_unlock(&lock);
}

HDErrorInfo hdGetError(void) {
    HDErrorInfo e = pending;
    if (fault_at_frame >= 0 && frames >= fault_at_frame && e.errorCode == HD_SUCCESS) {
        e.errorCode = HD_DEVICE_FAULT;
        e.internalErrorCode = 42;
        e.hHD = 1;
    }
    pending.errorCode = HD_SUCCESS;
    pending.internalErrorCode = 0;
    return e;
}
HDstring hdGetErrorString(HDerror code) {
    switch (code) {
    case HD_SUCCESS: return "No error";
    case HD_INVALID_ENUM: return "Invalid enumerant";
    case HD_INVALID_OPERATION: return "Invalid operation";
    case HD_DEVICE_FAULT: return "Device fault";
    case HD_COMM_ERROR: return "Communication error";
    default: return "Unknown error";
    }
}

static void *scheduler(void *arg) {
    (void)arg;
    struct timespec next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    while (1) {
        pthread_mutex_lock(&lock);
        int run = running;
        pthread_mutex_unlock(&lock);
        if (!run) break;
        for (int i = 0; i < n_callbacks; i++) {
            if (callbacks[i] && callbacks[i](user_data[i]) == HD_CALLBACK_DONE) callbacks[i] = NULL;
        }
        frames++;
        next.tv_nsec += 1000000;
        if (next.tv_nsec >= 1000000000) { next.tv_nsec -= 1000000000; next.tv_sec++; }
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
    }
    return NULL;
}

void hdStartScheduler(void) {
    if (!initialised) { set_error(HD_INVALID_OPERATION, 0); return; }
    pthread_mutex_lock(&lock);
    int was = running;
    running = 1;
    pthread_mutex_unlock(&lock);
    if (!was) pthread_create(&thread, NULL, scheduler, NULL);
}
void hdStopScheduler(void) {
    pthread_mutex_lock(&lock);
    int was = running;
    running = 0;
    pthread_mutex_unlock(&lock);
    if (was) pthread_join(thread, NULL);
}

#ifndef STUB_OMIT_SCHEDULE
HDSchedulerHandle hdScheduleAsynchronous(HDSchedulerCallback cb, void *data, HDushort priority) {
    (void)priority;
    if (n_callbacks >= 8) { set_error(0x0501, 0); return 0; }
    callbacks[n_callbacks] = cb;
    user_data[n_callbacks] = data;
    n_callbacks++;
    return (HDSchedulerHandle)n_callbacks;
}
#endif
void hdUnschedule(HDSchedulerHandle h) {
    if (h >= 1 && (int)h <= n_callbacks) callbacks[h - 1] = NULL;
}

/* ---- Test controls (not HDAPI) ---- */
void stub_set_buttons(int b) { buttons = b; }
void stub_fail_next(unsigned int code, int internal) { set_error(code, internal); }
void stub_fault_at_frame(long frame) { fault_at_frame = frame; }
void stub_set_nan(int on) { nan_angles = on; }
long stub_frames(void) { return frames; }
double stub_max_force(void) { return max_force_seen; }
long stub_forces_set(void) { return forces_set; }
long stub_nonzero_while_disabled(void) { return nonzero_while_disabled; }
int stub_force_enabled(void) { return force_enabled; }
int stub_running(void) { return running; }
int stub_active_callbacks(void) {
    int n = 0;
    for (int i = 0; i < n_callbacks; i++) n += callbacks[i] != NULL;
    return n;
}
void stub_last_force(double out[3]) {
    pthread_mutex_lock(&lock);
    memcpy(out, last_force, sizeof last_force);
    pthread_mutex_unlock(&lock);
}
/* The path, for tests to compare the angles that arrive. */
void stub_path(double t, double out[3]) { path(t, out); }
