"""The sorting-study generator: each place holds one group under the participant's own rule, the
truth records what defines the groups, and held-out nouns stay out of training."""

from __future__ import annotations

from sim_scenes.sorting import RULES, generate


def test_every_place_holds_one_group_of_the_participants_rule_and_groups_differ():
    study = generate(participants=60, test=20, seed=5)
    rules = set()
    for truth in study.truth.values():
        rules.add(truth.rule)
        groups: dict[int, set[str]] = {}
        for oid, place in truth.place_of.items():
            groups.setdefault(place, set()).add(truth.item_of[oid].group(truth.rule, truth.split_category))
        assert all(len(g) == 1 for g in groups.values())  # the recorded split category explains mixtures too
        assert len({next(iter(g)) for g in groups.values()}) == len(groups) >= 2
    assert rules == set(RULES)


def test_held_out_nouns_appear_only_in_test_scenes():
    study = generate(participants=60, test=20, seed=5)
    for pid, truth in study.truth.items():
        nouns = {item.noun for item in truth.item_of.values()}
        assert truth.test or not nouns & study.held_out, pid
    assert any(truth.unseen(study.held_out) for pid, truth in study.truth.items() if truth.test)
