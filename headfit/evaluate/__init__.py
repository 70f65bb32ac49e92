"""headfit.evaluate: the paper's metrics, LiDAR, tables, plots, masks, the QC verdict
and the report pages.
"""
