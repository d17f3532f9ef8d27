/*
 * cellctl motion-card ABI, version 1.
 *
 * A torque/encoder/digital-I/O card behind a small C interface, loaded by the
 * `motioncard` driver (drivers/motioncard.py) with ctypes. An integrator writes one
 * thin shared library that implements these functions over the card vendor's SDK;
 * cellctl does the units (counts, gear, direction, torque limits), the lifecycle and
 * the fault handling.
 *
 * Conventions
 * - Every function that can fail returns 0 on success and a negative MC_E_* code on
 *   failure; mc_last_error() then says why, in one line.
 * - The cyclic functions (mc_read_encoders, mc_write_torques, mc_write_dout,
 *   mc_read_din, mc_status) are called from the 1 kHz control loop: they must not
 *   block, allocate or log. They return the newest data the card has.
 * - Torques are motor-side N·m (the shim scales them to the card's ±10 V or
 *   current command); encoder positions are raw counts as the card counts them.
 * - Thread safety: one caller at a time per card (the control process).
 */
#ifndef CELLCTL_MOTIONCARD_H
#define CELLCTL_MOTIONCARD_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define MC_ABI_VERSION 1

/* error codes */
#define MC_OK 0
#define MC_E_ARG (-1)       /* a bad argument (axis count, null pointer) */
#define MC_E_OPEN (-2)      /* the card cannot be opened (not found, busy) */
#define MC_E_IO (-3)        /* the card did not answer */
#define MC_E_FAULT (-4)     /* the card is in a fault state (see mc_status) */
#define MC_E_STATE (-5)     /* not allowed now (e.g. torque while disabled) */

/* mc_status bits */
#define MC_ST_ENABLED 0x1u       /* the amplifiers are enabled */
#define MC_ST_AMP_FAULT 0x2u     /* an amplifier reports a fault */
#define MC_ST_ENCODER_FAULT 0x4u /* an encoder signal is lost */
#define MC_ST_WATCHDOG 0x8u      /* the card's own watchdog expired (no write in time) */
#define MC_ST_ESTOP 0x10u        /* the hardwired emergency stop input is open */

typedef struct mc_card mc_card; /* opaque */

int mc_abi_version(void);                 /* returns MC_ABI_VERSION */
/* options: a free-form string from the config (device path, board number...) */
mc_card *mc_open(const char *options);    /* NULL on failure: see mc_last_error(NULL) */
void mc_close(mc_card *card);
int mc_axes(mc_card *card);               /* torque axes (>= 1), or < 0 */
int mc_enable(mc_card *card, int on);     /* amplifiers on (1) or off (0) */
/* counts[n] and the card's timestamp of that sample in ns (monotonic) */
int mc_read_encoders(mc_card *card, int64_t *counts, int n, uint64_t *t_ns);
int mc_write_torques(mc_card *card, const double *motor_nm, int n);
int mc_write_dout(mc_card *card, uint32_t mask, uint32_t value);
int mc_read_din(mc_card *card, uint32_t *value);
uint32_t mc_status(mc_card *card);        /* MC_ST_* bits */
const char *mc_last_error(mc_card *card); /* never NULL; card may be NULL */

#ifdef __cplusplus
}
#endif
#endif
