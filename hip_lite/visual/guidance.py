"""Notebook 03's guidance settings by name: (omega, omega') of eps_hat = eps(unc) + omega (eps(cond) - eps(unc))
- omega' grad log g_psi. Nothing imported: the report names them without loading the video model, whose
import flushes denormal floats for the whole process (`noise_model`)."""

HIP_SETTING = "omega=4, omega'=1 (HiP)"
BEST_OF_8_SETTING = "omega=4, omega'=1, best of 8"    # HIP_SETTING, refined by selection (`BestOfK`)
GUIDANCE_SETTINGS = {HIP_SETTING: dict(omega=4.0, omega_prime=1.0),
                     "omega=4, omega'=0 (no refinement)": dict(omega=4.0, omega_prime=0.0),
                     "omega=8, omega'=1 (stronger CFG)": dict(omega=8.0, omega_prime=1.0),
                     "omega=1, omega'=1 (no CFG)": dict(omega=1.0, omega_prime=1.0),
                     "omega=0 (unconditional)": dict(omega=0.0, omega_prime=0.0)}
