"""The agent's container change rule, without ROS."""

import pytest

from bpp_agent.container_changes import ChangeRule, ContainerLedger


def test_no_fit_closes_the_fullest_used_container_ties_to_the_oldest():
    ledger = ContainerLedger(2, 1.0, ChangeRule(on_no_fit=True))
    assert ledger.fullest() is None                 # nothing to close: both empty
    ledger.placed(1, 0.3)
    ledger.placed(0, 0.3)
    assert ledger.fullest() == 0                    # a tie: the oldest (id 0)
    ledger.placed(1, 0.1)
    assert ledger.fullest() == 1
    ledger.changed(1, 2)
    assert ledger.ids == [0, 2] and ledger.fullest() == 0 and ledger.fill(1) == 0.0


def test_fill_level_and_idle_arrivals_call_a_container_full():
    ledger = ContainerLedger(2, 2.0, ChangeRule(idle_arrivals=3, fill_level=0.75))
    assert ledger.due() is None
    ledger.arrival(0)
    ledger.placed(0, 1.0)
    for _ in range(2):
        ledger.arrival(1)
        ledger.placed(1, 0.1)
    assert ledger.due() is None                     # container 0 idle for 2 of 3
    ledger.arrival(None)                            # a parcel that fitted nowhere
    slot, why = ledger.due()
    assert slot == 0 and 'none of the last 3' in why
    ledger.changed(0, 2)
    ledger.placed(1, 1.3)                           # container 1 at 75 %
    slot, why = ledger.due()
    assert slot == 1 and '75.0% full' in why
    ledger.changed(1, 3)
    for _ in range(5):
        ledger.arrival(None)
    assert ledger.due() is None                     # empty containers are never full


@pytest.mark.parametrize('kwargs, words', [({'idle_arrivals': -1}, 'idle_arrivals'),
                                           ({'fill_level': 1.5}, 'fill_level')])
def test_a_bad_rule_says_what_is_wrong(kwargs, words):
    with pytest.raises(ValueError, match=words):
        ChangeRule(**kwargs)
