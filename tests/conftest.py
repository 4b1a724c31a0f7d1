import pytest

import teledelay

PAPER = ("paper-fig3", "paper-fig4")


@pytest.fixture(scope="session")
def paper_runs():
    """The four runs of the paper study at the default sampling period, computed once."""
    return {(name, controller): teledelay.simulate(name, controller=controller)
            for name in PAPER for controller in ("adaptive", "pd-damping")}
