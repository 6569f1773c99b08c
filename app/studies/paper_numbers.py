"""The paper's own results, transcribed from its tables, to print beside ours.

Keys: (trajectory, controller) -> metrics in mm (RMSE, SD, SE) as in Tables 2-6; "mean" is the
paper's "Mean value on two trajectories". None where the paper gives no value.
"""

from __future__ import annotations

PaperRow = dict[str, float | None]

# Appendix B (simulation robot, Table B.1): only the mean RMSE and the FERMSE are given.
APPENDIX_B: dict[tuple[str, str], PaperRow] = {
    ("mean", "SMC"): {"rmse_mm": 1.288, "sd_mm": None, "se_mm": None},
    ("mean", "AFSMC"): {"rmse_mm": 0.305, "sd_mm": None, "se_mm": None},
}
APPENDIX_B_FERMSE_N = {"tendon 1": 0.090, "tendon 2": 0.106}  # AFSMC, mean on two trajectories

# Table 2: free space, experiment robot.
FREE_SPACE: dict[tuple[str, str], PaperRow] = {
    ("circle", "SMC"): {"rmse_mm": 1.275, "sd_mm": 0.575, "se_mm": 3.001},
    ("circle", "AFSMC"): {"rmse_mm": 0.543, "sd_mm": 0.322, "se_mm": 1.745},
    ("compound", "SMC"): {"rmse_mm": 1.396, "sd_mm": 0.737, "se_mm": None},
    ("compound", "AFSMC"): {"rmse_mm": 0.692, "sd_mm": 0.451, "se_mm": None},
    ("mean", "SMC"): {"rmse_mm": 1.336, "sd_mm": 0.656, "se_mm": 3.001},
    ("mean", "AFSMC"): {"rmse_mm": 0.618, "sd_mm": 0.387, "se_mm": 1.745},
}
FREE_SPACE_TEST = "t(8221.5) = -63.03, p < 0.001, Cohen's d = -1.25"

# Table 3: ablation, mean on two trajectories.
ABLATION: dict[tuple[str, str], PaperRow] = {
    ("mean", "AFSMC"): {"rmse_mm": 0.618, "sd_mm": 0.387, "se_mm": None},
    ("mean", "SMC+Fuzzy_f"): {"rmse_mm": 0.922, "sd_mm": 0.463, "se_mm": None},
    ("mean", "SMC+Fuzzy_s"): {"rmse_mm": 0.927, "sd_mm": 0.489, "se_mm": None},
    ("mean", "SMC"): {"rmse_mm": 1.336, "sd_mm": 0.656, "se_mm": None},
}

# Tables 4 and 5: loads; keyed (load_g, trajectory, controller).
LOAD_CONSTANT: dict[tuple[int, str, str], PaperRow] = {
    (50, "circle", "SMC"): {"rmse_mm": 6.364, "sd_mm": 1.944, "se_mm": 3.559},
    (50, "circle", "AFSMC"): {"rmse_mm": 2.253, "sd_mm": 0.815, "se_mm": 2.266},
    (50, "compound", "SMC"): {"rmse_mm": 6.332, "sd_mm": 1.505, "se_mm": None},
    (50, "compound", "AFSMC"): {"rmse_mm": 2.099, "sd_mm": 0.818, "se_mm": None},
    (50, "mean", "SMC"): {"rmse_mm": 6.348, "sd_mm": 1.725, "se_mm": 3.559},
    (50, "mean", "AFSMC"): {"rmse_mm": 2.176, "sd_mm": 0.817, "se_mm": 2.266},
    (100, "circle", "SMC"): {"rmse_mm": 14.461, "sd_mm": 3.565, "se_mm": 4.976},
    (100, "circle", "AFSMC"): {"rmse_mm": 3.994, "sd_mm": 1.539, "se_mm": 2.703},
    (100, "compound", "SMC"): {"rmse_mm": 15.284, "sd_mm": 3.378, "se_mm": None},
    (100, "compound", "AFSMC"): {"rmse_mm": 3.746, "sd_mm": 1.529, "se_mm": None},
    (100, "mean", "SMC"): {"rmse_mm": 14.873, "sd_mm": 3.472, "se_mm": 4.976},
    (100, "mean", "AFSMC"): {"rmse_mm": 3.870, "sd_mm": 1.534, "se_mm": 2.703},
}
LOAD_CONSTANT_TESTS = {50: "t(7173.0) = -150.54, p < 0.001, Cohen's d = -2.99",
                       100: "t(6923.7) = -202.18, p < 0.001, Cohen's d = -4.03"}
LOAD_VARIABLE: dict[tuple[int, str, str], PaperRow] = {
    (50, "circle", "SMC"): {"rmse_mm": 6.712, "sd_mm": 3.264, "se_mm": 7.386},
    (50, "circle", "AFSMC"): {"rmse_mm": 2.552, "sd_mm": 1.127, "se_mm": 4.342},
    (50, "compound", "SMC"): {"rmse_mm": 6.562, "sd_mm": 2.521, "se_mm": None},
    (50, "compound", "AFSMC"): {"rmse_mm": 2.496, "sd_mm": 0.936, "se_mm": None},
    (50, "mean", "SMC"): {"rmse_mm": 6.637, "sd_mm": 2.893, "se_mm": 7.386},
    (50, "mean", "AFSMC"): {"rmse_mm": 2.524, "sd_mm": 1.032, "se_mm": 4.342},
    (100, "circle", "SMC"): {"rmse_mm": 13.104, "sd_mm": 4.622, "se_mm": 7.531},
    (100, "circle", "AFSMC"): {"rmse_mm": 4.885, "sd_mm": 1.656, "se_mm": 4.781},
    (100, "compound", "SMC"): {"rmse_mm": 14.581, "sd_mm": 4.514, "se_mm": None},
    (100, "compound", "AFSMC"): {"rmse_mm": 4.751, "sd_mm": 1.553, "se_mm": None},
    (100, "mean", "SMC"): {"rmse_mm": 13.843, "sd_mm": 4.568, "se_mm": 7.531},
    (100, "mean", "AFSMC"): {"rmse_mm": 4.818, "sd_mm": 1.605, "se_mm": 4.781},
}
LOAD_VARIABLE_TESTS = {50: "t(6294.9) = -83.66, p < 0.001, Cohen's d = -1.67",
                       100: "t(6239.2) = -122.96, p < 0.001, Cohen's d = -2.45"}

# Table 6: mean RMSE on two trajectories by period (Exp. D1-D3); Table 7: mean |M ddq_r + C dq_r|.
SPEEDS: dict[tuple[float, str], float] = {
    (20.0, "RMRC"): 1.643, (20.0, "AFSMC"): 0.618,
    (10.0, "RMRC"): 3.034, (10.0, "AFSMC"): 1.233,
    (6.0, "RMRC"): 5.131, (6.0, "AFSMC"): 2.354,
}
DYNAMIC_TERMS_N: dict[tuple[float, str], float] = {
    (20.0, "circle"): 0.186, (20.0, "compound"): 0.181,
    (10.0, "circle"): 0.301, (10.0, "compound"): 0.340,
    (6.0, "circle"): 0.492, (6.0, "compound"): 0.671,
}
