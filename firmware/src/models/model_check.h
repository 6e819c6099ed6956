/* Compile-time checks of a model header against the header contract (the dimension macros, the
 * KIND, and the arrays' sizes), included by core/firmware.c when SL_MODEL_HEADER is defined.
 * A header whose macros or arrays disagree stops the build here, with a message naming the
 * mismatch. The content hash (SL_MODEL_HASH) cannot be recomputed by the preprocessor: the
 * build checks it before compiling (python -m host.codegen.flash check, run by CMake), and
 * sl_deepc_init / sl_rom_mpc_init check it again on the target (sl_deepc_model_hash,
 * sl_rom_mpc_model_hash). */
#ifndef SL_MODEL_CHECK_H
#define SL_MODEL_CHECK_H

#if !defined(SL_MODEL_HEADER)
#error "model_check.h: SL_MODEL_HEADER is not defined"
#endif
#include SL_MODEL_HEADER
#include "../core/sl_assert.h"
#include "avr_refusal.h" /* the ATmega2560 image refuses predictive models (measured: see there) */

/* --- every macro MODEL_INFO reports and the solver is sized by ---------------------------- */
#if !defined(SL_MODEL_HASH)
#error "model header: SL_MODEL_HASH is not defined (not a header written by softloop codegen?)"
#endif
#if !defined(SL_MODEL_KIND) || !defined(SL_MODEL_KIND_DEEPC) || !defined(SL_MODEL_KIND_ROM_MPC)
#error "model header: SL_MODEL_KIND, SL_MODEL_KIND_DEEPC or SL_MODEL_KIND_ROM_MPC is not defined"
#endif
#if !defined(SL_MODEL_NU) || !defined(SL_MODEL_NY) || !defined(SL_MODEL_NX)
#error "model header: SL_MODEL_NU, SL_MODEL_NY or SL_MODEL_NX is not defined"
#endif
#if !defined(SL_QP_N) || !defined(SL_QP_M)
#error "model header: SL_QP_N or SL_QP_M is not defined"
#endif
#if SL_MODEL_KIND_DEEPC != 1 || SL_MODEL_KIND_ROM_MPC != 2
#error "model header: SL_MODEL_KIND_DEEPC / SL_MODEL_KIND_ROM_MPC differ from the DBC's MODEL_INFO.KIND table (DEEPC 1, ROM_MPC 2)"
#endif
#if SL_MODEL_KIND != SL_MODEL_KIND_DEEPC && SL_MODEL_KIND != SL_MODEL_KIND_ROM_MPC
#error "model header: SL_MODEL_KIND is neither SL_MODEL_KIND_DEEPC nor SL_MODEL_KIND_ROM_MPC"
#endif
#if SL_MODEL_NU < 1 || SL_MODEL_NU > 255 || SL_MODEL_NY < 1 || SL_MODEL_NY > 255 || SL_MODEL_NX > 255
#error "model header: SL_MODEL_NU and SL_MODEL_NY must be 1..255 and SL_MODEL_NX 0..255 (MODEL_INFO's 8-bit fields)"
#endif
#if SL_QP_N < 1
#error "model header: SL_QP_N must be >= 1"
#endif

/* --- DeePC: the condensed QP's shape (host/control/deepc.py) ------------------------------- */
#if SL_MODEL_KIND == SL_MODEL_KIND_DEEPC
#if !defined(SL_MODEL_T_INI) || !defined(SL_MODEL_HORIZON) || !defined(SL_MODEL_NZ_INI)
#error "model header: SL_MODEL_T_INI, SL_MODEL_HORIZON or SL_MODEL_NZ_INI is not defined"
#endif
#if SL_MODEL_NX != 0
#error "model header: SL_MODEL_NX must be 0 for a DeePC model"
#endif
#if SL_QP_N != SL_MODEL_HORIZON * SL_MODEL_NU
#error "model header: SL_QP_N != SL_MODEL_HORIZON * SL_MODEL_NU (the QP's variables are the N future inputs)"
#endif
#if SL_QP_M != 0 && SL_QP_M != SL_MODEL_HORIZON * SL_MODEL_NU
#error "model header: SL_QP_M is neither 0 nor SL_MODEL_HORIZON * SL_MODEL_NU (one rate row per future input)"
#endif
#if SL_MODEL_NZ_INI != SL_MODEL_T_INI * (SL_MODEL_NU + SL_MODEL_NY)
#error "model header: SL_MODEL_NZ_INI != SL_MODEL_T_INI * (SL_MODEL_NU + SL_MODEL_NY)"
#endif
/* The arrays' declared sizes (a header that declares a literal size other than the macros'). */
SL_STATIC_ASSERT(sizeof(sl_model_H) == sizeof(float) * SL_QP_N * SL_QP_N,
                 model_header_sl_model_H_is_not_SL_QP_N_x_SL_QP_N);
SL_STATIC_ASSERT(sizeof(sl_model_F_ini) == sizeof(float) * SL_QP_N * SL_MODEL_NZ_INI,
                 model_header_sl_model_F_ini_is_not_SL_QP_N_x_SL_MODEL_NZ_INI);
SL_STATIC_ASSERT(sizeof(sl_model_F_ref) == sizeof(float) * SL_QP_N * SL_MODEL_HORIZON * SL_MODEL_NY,
                 model_header_sl_model_F_ref_is_not_SL_QP_N_x_HORIZON_NY);
#if SL_QP_M > 0
SL_STATIC_ASSERT(sizeof(sl_model_A_con) == sizeof(float) * SL_QP_M * SL_QP_N,
                 model_header_sl_model_A_con_is_not_SL_QP_M_x_SL_QP_N);
#endif
SL_STATIC_ASSERT(sizeof(sl_model_u_min) == sizeof(float) * SL_MODEL_NU, model_header_sl_model_u_min_is_not_SL_MODEL_NU);
SL_STATIC_ASSERT(sizeof(sl_model_u_max) == sizeof(float) * SL_MODEL_NU, model_header_sl_model_u_max_is_not_SL_MODEL_NU);
SL_STATIC_ASSERT(sizeof(sl_model_du_max) == sizeof(float) * SL_MODEL_NU, model_header_sl_model_du_max_is_not_SL_MODEL_NU);
/* the offset-free DeePC (host.learn.deepc.IncrementalDeePC): the flag is 1 and F_prev is there */
#if defined(SL_MODEL_DEEPC_INCREMENTAL)
#if SL_MODEL_DEEPC_INCREMENTAL != 1
#error "model header: SL_MODEL_DEEPC_INCREMENTAL is defined but not 1"
#endif
SL_STATIC_ASSERT(sizeof(sl_model_F_prev) == sizeof(float) * SL_QP_N * SL_MODEL_NU,
                 model_header_sl_model_F_prev_is_not_SL_QP_N_x_SL_MODEL_NU);
#endif
#endif

/* --- ROM-MPC: the condensed QP in the independent inputs (host/control/rom_mpc.py) -------- */
#if SL_MODEL_KIND == SL_MODEL_KIND_ROM_MPC
#if !defined(SL_MODEL_NU_PHYS) || !defined(SL_MODEL_HORIZON) || !defined(SL_MODEL_T_INI)
#error "model header: SL_MODEL_NU_PHYS, SL_MODEL_HORIZON or SL_MODEL_T_INI is not defined (ROM-MPC)"
#endif
#if !defined(SL_MODEL_RD)
#error "model header: SL_MODEL_RD (the model-array accessor) is not defined (ROM-MPC)"
#endif
#if SL_MODEL_NX < 1
#error "model header: SL_MODEL_NX must be >= 1 for a ROM-MPC model (the observer's state)"
#endif
#if SL_MODEL_T_INI != 0
#error "model header: SL_MODEL_T_INI must be 0 for a ROM-MPC model (no past window)"
#endif
#if SL_MODEL_NU_PHYS < SL_MODEL_NU || SL_MODEL_NU_PHYS > 255
#error "model header: SL_MODEL_NU_PHYS must be SL_MODEL_NU..255 (physical inputs u = u_op + T v)"
#endif
#if SL_QP_N != SL_MODEL_HORIZON * SL_MODEL_NU
#error "model header: SL_QP_N != SL_MODEL_HORIZON * SL_MODEL_NU (the QP's variables are the N future independent inputs)"
#endif
#if SL_QP_M != 0 && SL_QP_M != SL_MODEL_HORIZON * SL_MODEL_NU
#error "model header: SL_QP_M is neither 0 nor SL_MODEL_HORIZON * SL_MODEL_NU (one rate row per future independent input)"
#endif
SL_STATIC_ASSERT(sizeof(sl_model_A) == sizeof(float) * SL_MODEL_NX * SL_MODEL_NX,
                 model_header_sl_model_A_is_not_NX_x_NX);
SL_STATIC_ASSERT(sizeof(sl_model_B) == sizeof(float) * SL_MODEL_NX * SL_MODEL_NU_PHYS,
                 model_header_sl_model_B_is_not_NX_x_NU_PHYS);
SL_STATIC_ASSERT(sizeof(sl_model_C) == sizeof(float) * SL_MODEL_NY * SL_MODEL_NX,
                 model_header_sl_model_C_is_not_NY_x_NX);
SL_STATIC_ASSERT(sizeof(sl_model_D) == sizeof(float) * SL_MODEL_NY * SL_MODEL_NU_PHYS,
                 model_header_sl_model_D_is_not_NY_x_NU_PHYS);
SL_STATIC_ASSERT(sizeof(sl_model_L) == sizeof(float) * SL_MODEL_NX * SL_MODEL_NY,
                 model_header_sl_model_L_is_not_NX_x_NY);
SL_STATIC_ASSERT(sizeof(sl_model_T) == sizeof(float) * SL_MODEL_NU_PHYS * SL_MODEL_NU,
                 model_header_sl_model_T_is_not_NU_PHYS_x_NU);
SL_STATIC_ASSERT(sizeof(sl_model_u_op) == sizeof(float) * SL_MODEL_NU_PHYS, model_header_sl_model_u_op_is_not_NU_PHYS);
SL_STATIC_ASSERT(sizeof(sl_model_y_op) == sizeof(float) * SL_MODEL_NY, model_header_sl_model_y_op_is_not_NY);
SL_STATIC_ASSERT(sizeof(sl_model_H) == sizeof(float) * SL_QP_N * SL_QP_N,
                 model_header_sl_model_H_is_not_SL_QP_N_x_SL_QP_N);
SL_STATIC_ASSERT(sizeof(sl_model_F_x) == sizeof(float) * SL_QP_N * SL_MODEL_NX,
                 model_header_sl_model_F_x_is_not_SL_QP_N_x_NX);
SL_STATIC_ASSERT(sizeof(sl_model_F_ref) == sizeof(float) * SL_QP_N * SL_MODEL_HORIZON * SL_MODEL_NY,
                 model_header_sl_model_F_ref_is_not_SL_QP_N_x_HORIZON_NY);
SL_STATIC_ASSERT(sizeof(sl_model_F_p) == sizeof(float) * SL_QP_N * SL_MODEL_NU,
                 model_header_sl_model_F_p_is_not_SL_QP_N_x_NU);
#if SL_QP_M > 0
SL_STATIC_ASSERT(sizeof(sl_model_A_con) == sizeof(float) * SL_QP_M * SL_QP_N,
                 model_header_sl_model_A_con_is_not_SL_QP_M_x_SL_QP_N);
#endif
SL_STATIC_ASSERT(sizeof(sl_model_v_min) == sizeof(float) * SL_MODEL_NU, model_header_sl_model_v_min_is_not_SL_MODEL_NU);
SL_STATIC_ASSERT(sizeof(sl_model_v_max) == sizeof(float) * SL_MODEL_NU, model_header_sl_model_v_max_is_not_SL_MODEL_NU);
SL_STATIC_ASSERT(sizeof(sl_model_dv_max) == sizeof(float) * SL_MODEL_NU, model_header_sl_model_dv_max_is_not_SL_MODEL_NU);
#endif

/* --- the QP's setup products (SL_MODEL_QP_FACTORS: host/codegen/header.py) ---------------- */
#if defined(SL_MODEL_QP_FACTORS)
#if SL_MODEL_QP_FACTORS != 1
#error "model header: SL_MODEL_QP_FACTORS is defined but not 1"
#endif
#if !defined(SL_MODEL_QP_RHO) || !defined(SL_MODEL_QP_SIGMA) || !defined(SL_MODEL_QP_HAS_G) || \
    !defined(SL_MODEL_QP_FACTORS_HASH)
#error "model header: SL_MODEL_QP_FACTORS without SL_MODEL_QP_RHO, SL_MODEL_QP_SIGMA, SL_MODEL_QP_HAS_G or SL_MODEL_QP_FACTORS_HASH"
#endif
#if !defined(__AVR__) && (!defined(SL_QP_RAM_FACTORS) || SL_QP_RAM_FACTORS != 0)
#error "model header: SL_MODEL_QP_FACTORS, but SL_QP_RAM_FACTORS is not 0 (the workspace would hold a second copy of the factors)"
#endif
SL_STATIC_ASSERT(sizeof(sl_model_qp_L) == sizeof(float) * ((SL_QP_N * (SL_QP_N + 1)) / 2),
                 model_header_sl_model_qp_L_is_not_SL_QP_N_x_SL_QP_N_plus_1_over_2);
#if SL_MODEL_QP_HAS_G
SL_STATIC_ASSERT(sizeof(sl_model_qp_G) == sizeof(float) * SL_QP_N * SL_QP_N,
                 model_header_sl_model_qp_G_is_not_SL_QP_N_x_SL_QP_N);
SL_STATIC_ASSERT(sizeof(sl_model_qp_LH) == sizeof(float) * ((SL_QP_N * (SL_QP_N + 1)) / 2),
                 model_header_sl_model_qp_LH_is_not_SL_QP_N_x_SL_QP_N_plus_1_over_2);
SL_STATIC_ASSERT(sizeof(sl_model_qp_habs) == sizeof(float) * SL_QP_N, model_header_sl_model_qp_habs_is_not_SL_QP_N);
#endif
#endif

#endif
