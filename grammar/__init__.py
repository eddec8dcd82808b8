"""The .qfp project-file grammar, installed as the package ``qfit.grammar``."""
