"""Tracking (report section 3): one UKF per obstacle, and the world over time as the truth or the
trackers' belief (:mod:`fastron_ompl.tracking.worlds`)."""
