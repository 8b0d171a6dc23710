"""Controllers: the initial-experience path follower and BE-LMPC."""
