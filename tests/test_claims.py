"""The claims page's verdicts follow the rules pgsd_jax/experiments/claims.py states, on records
built here by hand (a verdict that ignored the numbers would fail one of these)."""

from __future__ import annotations

from pgsd_jax.experiments import claims

PAPER = {"lqr_parameters": 9000, "car_beats_pd_s": 20, "littledog_first_success_failures": 28,
         "littledog_converged_failures": 59, "littledog_success_after": 13,
         "littledog_trials_after": 20}  # fmt: skip


def _arm(pgsd, exact, reinforce, noreset, lqr):
    final = {"pgsd": pgsd, "exact": exact, "reinforce": reinforce, "reinforce_noreset": noreset,
             "lqr": lqr}  # fmt: skip
    return {"methods": {m: {"final": v} for m, v in final.items()}}


def _jumps(first, converged, after, reached):
    pgsd = {"first_climb": first, "converged": converged, "climbs_after": after,
            "converged_reached": reached, "seeds": 20}  # fmt: skip
    return {"jumps": {"methods": {"pgsd": pgsd}}}


CLAIMS = {  # short names of the rows: (where, claim)
    "fig4": ("Fig. 4", "PGSD far ahead of REINFORCE on the arm"),
    "fig5": ("Fig. 5", "PGSD's curve as good as the true gradient's"),
    "lqr": ("Fig. 5", "LQR (a time-varying controller) lowest on the arm"),
    "car": ("Fig. 7-9", "PGSD beats the car's initial PD controller quickly"),
    "learns": ("Section IV-C", "the sign rule learns the quadruped's jump"),
    "first": ("Section IV-C", "failures before the first climb"),
    "converged": ("Section IV-C", "failures before convergence"),
    "after": ("Section IV-C", "climbs of the next 20 attempts"),
    "theorem1": ("Section III", "Theorem 1's premise: epsilon small"),
}
EXPECTED = {  # verdicts that do not depend on the numbers here
    "first": "not comparable",
    "converged": "not comparable",
    "after": "not comparable",
    "theorem1": "differs",
}


def _by_claim(records):
    return {(r["where"], r["claim"]): r for r in claims.claims(records, PAPER)}


def _verdicts(rows) -> dict:
    return {short: rows[key]["verdict"] for short, key in CLAIMS.items()}


def test_verdicts_follow_the_numbers():
    records = {
        "arm_baselines": _arm(
            [1.0, 0.9, 1.1], [1.05, 1.0, 1.1], [5, 4, 6], [9, 8, 10], [0.1, 0.1, 0.1]
        ),  # fmt: skip
        "car_run": {"below_pd_s": {"pgsd": {"s": [12.0, 10.0, 14.0], "never": 0}}},
        "quadruped_run": _jumps([19.0, 17.0, 21.0], [22.0, 20.0, 24.0], [19.0, 18.0, 20.0], 20),
        "arm_compare": {"eps_cost_median": 0.9, "eps_cost_max": 4.0},
    }
    rows = _by_claim(records)
    assert _verdicts(rows) == {**EXPECTED, "car": "reproduced"} | {
        k: "reproduced" for k in ("fig4", "fig5", "lqr", "learns")
    }
    assert "lqr" in rows[CLAIMS["lqr"]]["why"] and "20 of 20" in rows[CLAIMS["learns"]]["why"]
    first = rows[CLAIMS["first"]]["values"]
    assert first["paper"] == 28 and claims.BEFORE not in first  # no before-record, no value

    # the same records, each number moved across its rule's line
    records["arm_baselines"] = _arm([1.0, 0.9, 1.1], [2.0, 1.8, 2.2], [1.05, 1.0, 1.1],
                                    [9, 8, 10], [3.0, 3.0, 3.0])  # fmt: skip
    records["car_run"] = {"below_pd_s": {"pgsd": {"s": [25.0, 22.0, 28.0], "never": 0}}}
    records["quadruped_run"] = _jumps([50.0, 40.0, 60.0], [None] * 3, [None] * 3, 4)
    records["quadruped_before"] = _jumps([21.6, 17.7, 25.6], [30.8, 27.3, 34.3],
                                         [16.7, 14.9, 18.6], 20)  # fmt: skip
    rows = _by_claim(records)
    assert _verdicts(rows) == {**EXPECTED} | {
        k: "differs" for k in ("fig4", "fig5", "lqr", "car", "learns")
    }
    assert "PGSD ends lower, 0.5x" in rows[CLAIMS["fig5"]]["why"]
    assert "lowest mean final cost: pgsd" in rows[CLAIMS["lqr"]]["why"]
    assert "4 of 20" in rows[CLAIMS["learns"]]["why"]
    first = rows[CLAIMS["first"]]["values"]
    assert first[claims.BEFORE] == [21.6, 17.7, 25.6] and first["pgsd"] == [50.0, 40.0, 60.0]


def test_a_missing_record_is_not_measured():
    rows = _by_claim({})
    assert {r["verdict"] for r in rows.values()} == {"not measured"}
    assert all(r["why"] == f"no {r['record']} record yet" for r in rows.values())
