/*
 * A loopback implementation of the motion-card ABI (drivers/motioncard.h), for
 * tests and for trying the driver without a card: each axis is a rigid inertia
 * driven by the torque written (encoders integrate it at the rate of the writes),
 * digital outputs loop back to the inputs, and faults can be injected.
 *
 * options: "axes=3 counts=4096 inertia=0.01 fail_open=0"
 * test hooks (not part of the ABI): mc_loopback_inject(card, status_bits, io_error)
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "../motioncard.h"

#define MAXAX 8

struct mc_card {
    int axes, enabled, io_error;
    uint32_t status_inject, dout;
    double counts_per_rev, inertia;
    double pos[MAXAX], vel[MAXAX], tau[MAXAX];
    uint64_t t_last;
    char err[160];
};

static char open_err[160] = "";

static uint64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static double opt(const char *s, const char *key, double dflt) {
    const char *p = s ? strstr(s, key) : NULL;
    if (!p) return dflt;
    p += strlen(key);
    if (*p != '=') return dflt;
    return atof(p + 1);
}

#ifndef LOOPBACK_ABI
#define LOOPBACK_ABI MC_ABI_VERSION  /* tests build one with another version */
#endif
int mc_abi_version(void) { return LOOPBACK_ABI; }

mc_card *mc_open(const char *options) {
    if (opt(options, "fail_open", 0) != 0) {
        snprintf(open_err, sizeof open_err, "loopback: no card (fail_open set)");
        return NULL;
    }
    mc_card *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    c->axes = (int)opt(options, "axes", 3);
    if (c->axes < 1 || c->axes > MAXAX) {
        snprintf(open_err, sizeof open_err, "loopback: axes must be 1..%d", MAXAX);
        free(c);
        return NULL;
    }
    c->counts_per_rev = opt(options, "counts", 4096);
    c->inertia = opt(options, "inertia", 0.01);
    c->t_last = now_ns();
    return c;
}

void mc_close(mc_card *c) { free(c); }

int mc_axes(mc_card *c) { return c ? c->axes : MC_E_ARG; }

static int check(mc_card *c) {
    if (!c) return MC_E_ARG;
    if (c->io_error) { snprintf(c->err, sizeof c->err, "loopback: injected I/O error"); return MC_E_IO; }
    if (c->status_inject & (MC_ST_AMP_FAULT | MC_ST_ENCODER_FAULT | MC_ST_ESTOP)) {
        snprintf(c->err, sizeof c->err, "loopback: card fault 0x%x", c->status_inject);
        return MC_E_FAULT;
    }
    return MC_OK;
}

int mc_enable(mc_card *c, int on) {
    int r = check(c);
    if (r) return r;
    c->enabled = on ? 1 : 0;
    if (!on) memset(c->tau, 0, sizeof c->tau);
    return MC_OK;
}

int mc_read_encoders(mc_card *c, int64_t *counts, int n, uint64_t *t_ns) {
    if (!c || !counts || n != c->axes) return MC_E_ARG;
    if (c->io_error) { snprintf(c->err, sizeof c->err, "loopback: injected I/O error"); return MC_E_IO; }
    for (int i = 0; i < n; i++) counts[i] = (int64_t)(c->pos[i] / 6.283185307179586 * c->counts_per_rev);
    if (t_ns) *t_ns = c->t_last;
    return MC_OK;
}

int mc_write_torques(mc_card *c, const double *tau, int n) {
    int r = check(c);
    if (r) return r;
    if (!tau || n != c->axes) return MC_E_ARG;
    if (!c->enabled) {
        snprintf(c->err, sizeof c->err, "loopback: torque while disabled");
        return MC_E_STATE;
    }
    uint64_t t = now_ns();
    double dt = (t - c->t_last) * 1e-9;
    if (dt > 0.01) dt = 0.01;
    for (int i = 0; i < n; i++) {
        c->tau[i] = tau[i];
        c->vel[i] += tau[i] / c->inertia * dt;
        c->pos[i] += c->vel[i] * dt;
    }
    c->t_last = t;
    return MC_OK;
}

int mc_write_dout(mc_card *c, uint32_t mask, uint32_t value) {
    int r = check(c);
    if (r) return r;
    c->dout = (c->dout & ~mask) | (value & mask);
    return MC_OK;
}

int mc_read_din(mc_card *c, uint32_t *value) {
    if (!c || !value) return MC_E_ARG;
    if (c->io_error) { snprintf(c->err, sizeof c->err, "loopback: injected I/O error"); return MC_E_IO; }
    *value = c->dout; /* loopback: outputs wired to inputs */
    return MC_OK;
}

uint32_t mc_status(mc_card *c) {
    if (!c) return 0;
    return (c->enabled ? MC_ST_ENABLED : 0) | c->status_inject;
}

const char *mc_last_error(mc_card *c) { return c ? c->err : open_err; }

/* test hooks */
void mc_loopback_inject(mc_card *c, uint32_t status_bits, int io_error) {
    c->status_inject = status_bits;
    c->io_error = io_error;
}
double mc_loopback_torque(mc_card *c, int axis) { return c->tau[axis]; }
