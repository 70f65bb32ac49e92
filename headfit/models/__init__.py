"""headfit.models: morphable head models: the open model, its build, loaders of
licensed models, checks, UV layouts.
"""
