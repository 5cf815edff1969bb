"""Learned collision models (report section 1): Fastron and its feature maps, per-link and workspace
forms, the hybrid band, active learning and persistence. Builds on :mod:`fastron_ompl.geometry`."""
