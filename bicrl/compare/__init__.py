"""Comparing the sampler kernels on one problem: speed, ESS, R-hat and accuracy, as a table.

:mod:`~bicrl.compare.measure` runs and measures each kernel (it drives the samplers, so it
lives above :mod:`bicrl.samplers`); :mod:`~bicrl.compare.table` formats the rows.
"""

from bicrl.compare.measure import COLUMNS, KernelComparison, compare_kernels, measure_kernel
from bicrl.compare.table import csv_text, markdown_table

__all__ = ["COLUMNS", "KernelComparison", "compare_kernels", "csv_text", "markdown_table", "measure_kernel"]
