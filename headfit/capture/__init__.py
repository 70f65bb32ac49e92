"""headfit.capture: what comes in: frames of videos and photo sets, their EXIF cameras,
sample sheets, RealSense recordings.
"""
