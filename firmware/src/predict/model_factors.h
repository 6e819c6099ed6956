/* The model header's QP setup products (host/codegen/qp_factors.py, written by softloop codegen)
 * as the sl_qp_factors_t that sl_qp_setup_factored takes, shared by the predictors (deepc.c,
 * rom_mpc.c). Include after qp.h (which includes SL_MODEL_HEADER).
 *
 * SL_MODEL_FACTORS_USED is 1 when the header carries factors and the target can read them
 * through plain pointers (not on the AVR, where the header's arrays are in PROGMEM);
 * SL_MODEL_FACTORS_G is 1 when it also carries the exact path's H^-1, LH and |H| row sums and
 * this build has the exact path. sl_model_qp_factors() fills the factors and sets the settings'
 * rho and sigma to the header's (they are in the factor). */
#ifndef SL_MODEL_FACTORS_H
#define SL_MODEL_FACTORS_H

#include "qp.h"

#if defined(SL_MODEL_QP_FACTORS) && SL_MODEL_QP_FACTORS && !defined(__AVR__)
#define SL_MODEL_FACTORS_USED 1
#if SL_QP_ACTIVE_SET && defined(SL_MODEL_QP_HAS_G) && SL_MODEL_QP_HAS_G
#define SL_MODEL_FACTORS_G 1
#else
#define SL_MODEL_FACTORS_G 0
#endif

static inline void sl_model_qp_factors(sl_qp_factors_t *f, sl_qp_settings_t *st)
{
    st->rho = SL_MODEL_QP_RHO;
    st->sigma = SL_MODEL_QP_SIGMA;
    f->L = sl_model_qp_L;
#if SL_MODEL_FACTORS_G
    f->G = sl_model_qp_G;
    f->LH = sl_model_qp_LH;
    f->habs = sl_model_qp_habs;
#else
    f->G = NULL;
    f->LH = NULL;
    f->habs = NULL;
#endif
    f->rho = SL_MODEL_QP_RHO;
    f->sigma = SL_MODEL_QP_SIGMA;
}
#else
#define SL_MODEL_FACTORS_USED 0
#define SL_MODEL_FACTORS_G 0
#endif

#endif
