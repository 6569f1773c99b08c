"""Residual analysis: is the residual between a model and a recorded run explained by noise?"""

from .diagnostics import (ARFilter, CrossResult, LjungBoxResult, WhitenessReport, acf_band,
                          ar_order_aic, autocorrelation, ccf_band, cross_correlation, ljung_box,
                          pair_counts, prewhiten, whiteness_report)

__all__ = [
    "ARFilter", "CrossResult", "LjungBoxResult", "WhitenessReport", "acf_band", "ar_order_aic",
    "autocorrelation", "ccf_band", "cross_correlation", "ljung_box", "pair_counts", "prewhiten",
    "whiteness_report",
]
