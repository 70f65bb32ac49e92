"""headfit.faces: the 68 facial landmarks in every frame (dlib)."""
