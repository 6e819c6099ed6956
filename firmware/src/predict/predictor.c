/* The predictive controller over the image's model header (see predictor.h). */
#include "predictor.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

#include "../core/sl_assert.h"
#include "deepc.h"

#if defined(SL_MODEL_HEADER) && defined(SL_MODEL_KIND_ROM_MPC) && (SL_MODEL_KIND == SL_MODEL_KIND_ROM_MPC)
#include "rom_mpc.h"
#endif

#if defined(SL_DEEPC_ENABLED)
#define PRED_KIND_DEEPC 1
#define PRED_NU ((uint32_t)SL_MODEL_NU)
#define PRED_REF_OFFSET 0u /* DeePC's future window starts at y(t) */
#elif defined(SL_ROM_MPC_ENABLED)
#define PRED_KIND_ROM 1
#define PRED_NU ((uint32_t)SL_MODEL_NU_PHYS)
#define PRED_REF_OFFSET 1u /* the ROM-MPC predicts y(t+1) .. y(t+N) */
#endif

SL_STATIC_ASSERT(SL_PRED_SOLVED == 1 && SL_PRED_DUAL_INFEASIBLE == 5, pred_status_extends_qp_status);

#if defined(PRED_KIND_DEEPC) || defined(PRED_KIND_ROM)
#define PRED_ENABLED 1
#define PRED_NY ((uint32_t)SL_MODEL_NY)
#define PRED_N ((uint32_t)SL_MODEL_HORIZON)
#define PRED_PAIRS ((PRED_NY + 1u) / 2u)
/* The reference ring: a power of two of at least 2 (N + 2) steps, so that the host can upload
 * one horizon ahead while the current window is read. */
#define PRED_RING_NEED (2u * ((uint32_t)SL_MODEL_HORIZON + 2u))
#define PRED_RING                                                               \
    (PRED_RING_NEED <= 16u ? 16u : PRED_RING_NEED <= 32u ? 32u : PRED_RING_NEED <= 64u ? 64u \
     : PRED_RING_NEED <= 128u ? 128u : 256u)
SL_STATIC_ASSERT(PRED_RING_NEED <= 256u, horizon_fits_reference_ring);
SL_STATIC_ASSERT(PRED_PAIRS <= 16u, outputs_fit_reference_pairs);
SL_STATIC_ASSERT(PRED_NU <= 8u, inputs_fit_chambers);

typedef struct {
    bool ok;                            /* init succeeded */
    uint32_t step;                      /* next step's index */
    uint8_t fail_streak;
    uint32_t ref_short;
    float u_safe[PRED_NU];              /* last applied input */
    float y_last[PRED_NY];              /* last complete, finite measurement */
    bool have_y;                        /* y_last is set */
    float ref[PRED_RING][PRED_NY];      /* y_ref by step, slot = step mod PRED_RING */
    uint16_t ref_tag[PRED_RING];        /* the step (mod 2^16) a slot holds */
    uint16_t ref_mask[PRED_RING];       /* pairs of that step received (bit per pair) */
    float window[(SL_MODEL_HORIZON) * (SL_MODEL_NY)]; /* this step's y_ref, time-major */
    /* the last step's pair (u(k), y(k)), pushed into the windows / the observer at the start
     * of the next step (or replaced first by sl_pred_reject_last: u(k) was not applied) */
    bool pending;
    float pend_u[PRED_NU];
    float pend_u_held[PRED_NU];         /* the input held before it (u(k-1)) */
    float pend_y[PRED_NY];
#if defined(PRED_KIND_DEEPC)
    sl_deepc_workspace_t ws;
#else
    sl_rom_mpc_workspace_t ws;
#endif
} pred_t;

static pred_t s_p;

#define PRED_FULL_MASK ((uint16_t)((1u << PRED_PAIRS) - 1u))

static bool ref_present(uint32_t step)
{
    const uint32_t slot = step & (PRED_RING - 1u);
    return s_p.ref_tag[slot] == (uint16_t)step && s_p.ref_mask[slot] == PRED_FULL_MASK;
}

bool sl_pred_available(void) { return s_p.ok; }
uint8_t sl_pred_n_inputs(void) { return (uint8_t)PRED_NU; }
uint8_t sl_pred_n_outputs(void) { return (uint8_t)PRED_NY; }

uint32_t sl_pred_period_ms(void)
{
    const float ms = (float)SL_MODEL_DT_S * 1000.0f;
    const long r = lroundf(ms);
    return r < 1 ? 1u : (uint32_t)r;
}

uint32_t sl_pred_model_hash(void) { return (uint32_t)SL_MODEL_HASH; }

uint32_t sl_pred_deadline_cycles(uint32_t cycles_per_ms)
{
    const uint64_t c = (uint64_t)sl_pred_period_ms() * cycles_per_ms * SL_PRED_DEADLINE_PCT / 100u;
    return c > 0xFFFFFFFFu ? 0xFFFFFFFFu : (uint32_t)c;
}

sl_err_t sl_pred_init_deadline(uint32_t (*cycle_fn)(void), uint32_t max_cycles)
{
    memset(&s_p, 0, sizeof s_p);
    if (cycle_fn != NULL && max_cycles == 0u) {
        return SL_ERR_RANGE; /* a budget of 0 cycles would allow no iteration at all */
    }
    sl_err_t e;
#if defined(PRED_KIND_DEEPC)
    sl_deepc_settings_t st;
    sl_deepc_settings_default(&st);
#else
    sl_rom_mpc_settings_t st;
    sl_rom_mpc_settings_default(&st);
#endif
    st.qp.cycle_fn = cycle_fn;
    st.qp.max_cycles = cycle_fn != NULL ? max_cycles : 0u;
#if defined(PRED_KIND_DEEPC)
    e = sl_deepc_init(&s_p.ws, &st);
#else
    e = sl_rom_mpc_init(&s_p.ws, &st);
#endif
    s_p.ok = (e == SL_OK);
    return e;
}

sl_err_t sl_pred_init(void) { return sl_pred_init_deadline(NULL, 0u); }

void sl_pred_begin(const float *u_now)
{
    if (!s_p.ok) {
        return;
    }
#if defined(PRED_KIND_DEEPC)
    sl_deepc_reset(&s_p.ws);
#else
    sl_rom_mpc_reset(&s_p.ws);
#endif
    s_p.step = 0u;
    s_p.fail_streak = 0u;
    s_p.ref_short = 0u;
    s_p.have_y = false;
    s_p.pending = false;
    for (uint32_t j = 0; j < PRED_NU; ++j) {
        const float v = (u_now != NULL) ? u_now[j] : 0.0f;
        s_p.u_safe[j] = isfinite(v) ? v : 0.0f;
    }
}

void sl_pred_end(void)
{
    memset(s_p.ref_mask, 0, sizeof s_p.ref_mask);
    s_p.step = 0u; /* the next session's uploads count from its step 0 */
    s_p.pending = false;
}

uint32_t sl_pred_next_step(void) { return s_p.step; }

bool sl_pred_reject_last(void)
{
    if (!s_p.ok || !s_p.pending) {
        return false;
    }
    memcpy(s_p.pend_u, s_p.pend_u_held, sizeof s_p.pend_u);
    memcpy(s_p.u_safe, s_p.pend_u_held, sizeof s_p.u_safe);
    if (s_p.fail_streak < 255u) {
        s_p.fail_streak++;
    }
    return true;
}

/* The last step's pair joins the past windows (DeePC) / corrects the observer (ROM-MPC). */
static void push_pending(void)
{
    if (!s_p.pending) {
        return;
    }
    s_p.pending = false;
#if defined(PRED_KIND_DEEPC)
    (void)sl_deepc_push(&s_p.ws, s_p.pend_u, s_p.pend_y);
#else
    (void)sl_rom_mpc_observe(&s_p.ws, s_p.pend_u, s_p.pend_y);
#endif
}

uint32_t sl_pred_ring_steps(void) { return PRED_RING; }

bool sl_pred_set_reference(uint16_t step, uint8_t pair, float y_a, float y_b)
{
    if (!s_p.ok || pair >= PRED_PAIRS || !isfinite(y_a) || !isfinite(y_b)) {
        return false;
    }
    /* only the steps the ring can hold: from the next step on, less than PRED_RING ahead (an
     * older or farther step would overwrite one still to come) */
    if ((uint16_t)(step - (uint16_t)s_p.step) >= PRED_RING) {
        return false;
    }
    const uint32_t slot = (uint32_t)step & (PRED_RING - 1u);
    if (s_p.ref_tag[slot] != step) {
        s_p.ref_tag[slot] = step; /* a new step takes the slot over */
        s_p.ref_mask[slot] = 0u;
    }
    s_p.ref[slot][2u * pair] = y_a;
    if (2u * pair + 1u < PRED_NY) {
        s_p.ref[slot][2u * pair + 1u] = y_b;
    }
    s_p.ref_mask[slot] = (uint16_t)(s_p.ref_mask[slot] | (1u << pair));
    return true;
}

uint32_t sl_pred_ref_short(void) { return s_p.ref_short; }

/* Fills s_p.window from the ring; false if its first sample is missing. */
static bool fetch_window(uint32_t first)
{
    if (!ref_present(first)) {
        return false;
    }
    uint32_t have = first;
    bool short_window = false;
    for (uint32_t i = 0; i < PRED_N; ++i) {
        const uint32_t k = first + i;
        if (!short_window && ref_present(k)) {
            have = k;
        } else {
            short_window = true; /* hold the last sample present from here on */
        }
        memcpy(&s_p.window[i * PRED_NY], s_p.ref[have & (PRED_RING - 1u)], PRED_NY * sizeof(float));
    }
    if (short_window) {
        s_p.ref_short++;
    }
    return true;
}

static bool all_finite(const float *v, uint32_t n)
{
    for (uint32_t i = 0; i < n; ++i) {
        if (!isfinite(v[i])) return false;
    }
    return true;
}

sl_pred_status_t sl_pred_step(const float *y, bool y_fresh, float *u_out, sl_pred_info_t *info)
{
    sl_pred_info_t inf;
    memset(&inf, 0, sizeof inf);
    inf.status = SL_PRED_REFUSED;
    inf.err = SL_ERR_STATE;
    inf.held = true;
    if (!s_p.ok || u_out == NULL) {
        if (info != NULL) *info = inf;
        return inf.status;
    }
    inf.step = s_p.step;
    inf.err = SL_OK;
    push_pending(); /* step k-1's pair, with the input that was applied */
    float u[PRED_NU];
    memcpy(u, s_p.u_safe, sizeof u);
    const bool y_ok = (y != NULL) && y_fresh && all_finite(y, PRED_NY);
#if defined(PRED_KIND_DEEPC)
    const bool warm = sl_deepc_ready(&s_p.ws);
#else
    const bool warm = true;
#endif
    if (!y_ok) {
        inf.status = SL_PRED_NO_MEASUREMENT;
    } else if (!warm) {
        inf.status = SL_PRED_WARMUP;
    } else if (!fetch_window(s_p.step + PRED_REF_OFFSET)) {
        inf.status = SL_PRED_NO_REFERENCE;
    } else {
#if defined(PRED_KIND_DEEPC)
        sl_deepc_info_t di;
        const sl_err_t e = sl_deepc_step(&s_p.ws, s_p.window, s_p.u_safe, u, &di);
#else
        sl_rom_mpc_info_t di;
        const sl_err_t e = sl_rom_mpc_step(&s_p.ws, s_p.window, s_p.u_safe, u, &di);
#endif
        inf.iter = di.qp.iter;
        inf.cycles = di.qp.cycles;
        if (e != SL_OK) {
            inf.status = SL_PRED_REFUSED;
            inf.err = e;
        } else {
            inf.status = (sl_pred_status_t)di.qp.status;
        }
        if (di.held || inf.status != SL_PRED_SOLVED) {
            memcpy(u, s_p.u_safe, sizeof u);
        }
    }
    /* the pair (u(k), y(k)) joins the past at the start of the next step (push_pending), so
     * that a u(k) the caller could not apply in time is replaced first (sl_pred_reject_last).
     * A missing measurement is held (the last one received stands in for it, so that the
     * windows stay aligned in time and one dropout does not refuse the next T_INI steps); the
     * step itself already counted as a failure. Before any measurement, NaN: the DeePC steps
     * are refused until it has left the window. */
    {
        if (y_ok) {
            memcpy(s_p.y_last, y, sizeof s_p.y_last);
            s_p.have_y = true;
        }
        for (uint32_t i = 0; i < PRED_NY; ++i) {
            s_p.pend_y[i] = s_p.have_y ? s_p.y_last[i] : (float)NAN;
        }
        memcpy(s_p.pend_u, u, sizeof s_p.pend_u);
        memcpy(s_p.pend_u_held, s_p.u_safe, sizeof s_p.pend_u_held);
        s_p.pending = true;
    }
    inf.held = (inf.status != SL_PRED_SOLVED);
    if (inf.status == SL_PRED_SOLVED || inf.status == SL_PRED_WARMUP) {
        s_p.fail_streak = 0u;
    } else if (s_p.fail_streak < 255u) {
        s_p.fail_streak++;
    }
    inf.fail_streak = s_p.fail_streak;
    memcpy(s_p.u_safe, u, sizeof u);
    memcpy(u_out, u, sizeof u);
    s_p.step++;
    if (info != NULL) *info = inf;
    return inf.status;
}

#else /* no predictive model in this image */

bool sl_pred_available(void) { return false; }
uint8_t sl_pred_n_inputs(void) { return 0u; }
uint8_t sl_pred_n_outputs(void) { return 0u; }
uint32_t sl_pred_period_ms(void) { return 0u; }
uint32_t sl_pred_model_hash(void) { return 0u; }
sl_err_t sl_pred_init(void) { return SL_ERR_STATE; }
sl_err_t sl_pred_init_deadline(uint32_t (*cycle_fn)(void), uint32_t max_cycles)
{
    (void)cycle_fn; (void)max_cycles;
    return SL_ERR_STATE;
}
uint32_t sl_pred_deadline_cycles(uint32_t cycles_per_ms) { (void)cycles_per_ms; return 0u; }
void sl_pred_begin(const float *u_now) { (void)u_now; }
void sl_pred_end(void) {}
uint32_t sl_pred_next_step(void) { return 0u; }
bool sl_pred_reject_last(void) { return false; }
bool sl_pred_set_reference(uint16_t step, uint8_t pair, float y_a, float y_b)
{
    (void)step; (void)pair; (void)y_a; (void)y_b;
    return false;
}
uint32_t sl_pred_ref_short(void) { return 0u; }
uint32_t sl_pred_ring_steps(void) { return 0u; }
sl_pred_status_t sl_pred_step(const float *y, bool y_fresh, float *u_out, sl_pred_info_t *info)
{
    (void)y; (void)y_fresh; (void)u_out;
    if (info != NULL) {
        memset(info, 0, sizeof *info);
        info->status = SL_PRED_REFUSED;
        info->err = SL_ERR_STATE;
        info->held = true;
    }
    return SL_PRED_REFUSED;
}

#endif
