"""A training interruption for resume tests: ``train(..., on_iteration=stop_after(k))`` raises
:class:`Interrupt` after iteration ``k``, as a Ctrl-C or a killed job would stop the run."""


class Interrupt(Exception):
    pass


def stop_after(iteration_to_stop):
    def hook(iteration, row):
        if iteration == iteration_to_stop:
            raise Interrupt
    return hook
