"""Entry point of the verb (in progress)."""


def run(cfg, outdir):
    raise NotImplementedError
