"""Signal ids (C: `enum fm_sig`) and their formats, for saturation counts and headroom.

SIGNALS[i] = (name, unit, word_bits, frac_bits, struct, slot): the value lives in
`struct.slot` of the controller after each step (struct "" = the controller itself,
"eso_v"/"eso_w"/"smc_v"/"smc_w" = its channel structs). Ints and strings only.
"""

from __future__ import annotations

from firmware_model import qformats as qf

SIGNALS: tuple[tuple[str, str, int, int, str, str], ...] = (
    ("dc_r", "count/tick", 32, 0, "", "dc_r"),
    ("dc_l", "count/tick", 32, 0, "", "dc_l"),
    ("v_meas", "m/s", 32, qf.FRAC_VEL, "", "v_meas"),
    ("w_meas", "rad/s", 32, qf.FRAC_VEL, "", "w_meas"),
    ("ds", "m/tick", 32, qf.FRAC_POS_ACC, "", "ds"),
    ("dth", "turn/tick", 64, qf.FRAC_TURN_ACC, "", "dth"),
    ("x_o", "m", 64, qf.FRAC_POS_ACC, "", "x_o"),
    ("y_o", "m", 64, qf.FRAC_POS_ACC, "", "y_o"),
    ("turns", "turn", 32, 0, "", "turns"),
    ("x_com", "m", 32, qf.FRAC_POS, "", "x_com"),
    ("y_com", "m", 32, qf.FRAC_POS, "", "y_com"),
    ("dx_ref", "m", 32, qf.FRAC_POS, "", "dx_ref"),
    ("dy_ref", "m", 32, qf.FRAC_POS, "", "dy_ref"),
    ("e_x", "m", 32, qf.FRAC_VEL, "", "e_x"),
    ("e_y", "m", 32, qf.FRAC_VEL, "", "e_y"),
    ("e_th", "rad (BAM, 2^31 = pi)", 32, 0, "", "e_th"),
    ("ex_t", "m", 32, qf.FRAC_VEL, "", "ex_t"),
    ("ey_t", "m", 32, qf.FRAC_VEL, "", "ey_t"),
    ("v_p", "m/s", 32, qf.FRAC_VEL, "", "v_p"),
    ("w_p", "rad/s", 32, qf.FRAC_VEL, "", "w_p"),
    ("k2_vr", "1/(m s)", 32, qf.FRAC_VEL, "", "k2_vr"),
    ("k3_vr", "1/s", 32, qf.FRAC_VEL, "", "k3_vr"),
    ("vdot_v", "m/s^2", 32, qf.FRAC_ACC, "", "vdot_v"),
    ("vdot_w", "rad/s^2", 32, qf.FRAC_ACC, "", "vdot_w"),
    ("e1_v", "m/s", 32, qf.FRAC_VEL, "eso_v", "e1"),
    ("e1_w", "rad/s", 32, qf.FRAC_VEL, "eso_w", "e1"),
    ("eso_acc_v", "m/s^2", 32, qf.FRAC_ACC, "eso_v", "acc"),
    ("eso_acc_w", "rad/s^2", 32, qf.FRAC_ACC, "eso_w", "acc"),
    ("x1hat_v", "m/s", 32, qf.FRAC_VEL, "eso_v", "x1hat"),
    ("x1hat_w", "rad/s", 32, qf.FRAC_VEL, "eso_w", "x1hat"),
    ("fal_e1_v", "(m/s)^0.25", 32, qf.FRAC_FAL, "eso_v", "fal"),
    ("fal_e1_w", "(rad/s)^0.25", 32, qf.FRAC_FAL, "eso_w", "fal"),
    ("x2hat_v", "m/s^2", 32, qf.FRAC_ACC, "eso_v", "x2hat"),
    ("x2hat_w", "rad/s^2", 32, qf.FRAC_ACC, "eso_w", "x2hat"),
    ("eps_v", "m/s", 32, qf.FRAC_VEL, "smc_v", "eps"),
    ("eps_w", "rad/s", 32, qf.FRAC_VEL, "smc_w", "eps"),
    ("fal_eps_v", "(m/s)^0.25", 32, qf.FRAC_FAL, "smc_v", "fal"),
    ("fal_eps_w", "(rad/s)^0.25", 32, qf.FRAC_FAL, "smc_w", "fal"),
    ("integ_v", "(m/s)^0.25 s", 32, qf.FRAC_INT, "smc_v", "integ"),
    ("integ_w", "(rad/s)^0.25 s", 32, qf.FRAC_INT, "smc_w", "integ"),
    ("s_v", "m/s", 32, qf.FRAC_VEL, "smc_v", "s"),
    ("s_w", "rad/s", 32, qf.FRAC_VEL, "smc_w", "s"),
    ("smc_acc_v", "m/s^2", 32, qf.FRAC_ACC, "smc_v", "acc"),
    ("smc_acc_w", "rad/s^2", 32, qf.FRAC_ACC, "smc_w", "acc"),
    ("u1", "V", 64, qf.FRAC_VOLT, "smc_v", "u"),
    ("u2", "V", 64, qf.FRAC_VOLT, "smc_w", "u"),
    ("u_r", "V", 32, qf.FRAC_VOLT, "", "u_r"),
    ("u_l", "V", 32, qf.FRAC_VOLT, "", "u_l"),
    # wheel-speed estimator (PLL; all zero with the count-difference estimator)
    ("pll_q_r", "count", 32, qf.FRAC_PLL, "pll_r", "q"),
    ("pll_q_l", "count", 32, qf.FRAC_PLL, "pll_l", "q"),
    ("pll_om_r", "count/tick", 32, qf.FRAC_PLL, "pll_r", "om"),
    ("pll_om_l", "count/tick", 32, qf.FRAC_PLL, "pll_l", "om"),
    ("om_sum", "count/tick", 32, qf.FRAC_PLL, "", "om_sum"),
    ("om_diff", "count/tick", 32, qf.FRAC_PLL, "", "om_diff"),
)

_IDS = {s[0]: i for i, s in enumerate(SIGNALS)}
N_SIGNALS = len(SIGNALS)
SIG_DC_R = _IDS["dc_r"]
SIG_V = _IDS["v_meas"]
SIG_W = _IDS["w_meas"]
SIG_DS = _IDS["ds"]
SIG_TURNS = _IDS["turns"]
SIG_X_COM = _IDS["x_com"]
SIG_Y_COM = _IDS["y_com"]
SIG_DX_REF = _IDS["dx_ref"]
SIG_DY_REF = _IDS["dy_ref"]
SIG_E_X = _IDS["e_x"]
SIG_E_Y = _IDS["e_y"]
SIG_EX_T = _IDS["ex_t"]
SIG_EY_T = _IDS["ey_t"]
SIG_V_P = _IDS["v_p"]
SIG_W_P = _IDS["w_p"]
SIG_K2_VR = _IDS["k2_vr"]
SIG_K3_VR = _IDS["k3_vr"]
SIG_VDOT_V = _IDS["vdot_v"]
SIG_VDOT_W = _IDS["vdot_w"]
# Per-channel ids: channel w is channel v + 1 for every pair below.
SIG_E1 = _IDS["e1_v"]
SIG_ESO_ACC = _IDS["eso_acc_v"]
SIG_X1HAT = _IDS["x1hat_v"]
SIG_X2HAT = _IDS["x2hat_v"]
SIG_EPS = _IDS["eps_v"]
SIG_S = _IDS["s_v"]
SIG_SMC_ACC = _IDS["smc_acc_v"]
SIG_PLL_Q = _IDS["pll_q_r"]  # channel l = r + 1
SIG_PLL_OM = _IDS["pll_om_r"]
SIG_OM_SUM = _IDS["om_sum"]
SIG_OM_DIFF = _IDS["om_diff"]
