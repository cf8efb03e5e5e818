"""Generate the SYNTHETIC demand history of the sample networks (deterministic).

90 days of hourly flow, 2026-09-01 to 2026-11-29, local time Europe/Rome, in the shape a
SCADA historian exports (``timestamp,<column>``), for the demand pattern group of each
sample network: a weekday / weekend daily shape, a seasonal drift (-12 % from September to
November), AR(1) noise, and a few realistic defects -- a 1-h gap, a 5-h gap, an empty
value, a negative value, a spike, a duplicated row and the 25-hour day of the October
clock change (02:00 appears twice). The mean flow equals the model's mean demand of
that pattern group, so an average day reproduces the INP's demand.

    python sample_networks/generate_history.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import wntr

HERE = Path(__file__).resolve().parent
M3S_TO_GPM = 15850.323141

SITES = {
    "net3": ("Net3.inp", "residential_gpm", ["1"], 3),
    "net6": ("Net6.inp", "total_gpm", ["PATTERN-2"], 6),
}

WEEKDAY = np.array([0.55, 0.48, 0.45, 0.45, 0.50, 0.70, 1.10, 1.45, 1.40, 1.20, 1.10, 1.08,
                    1.12, 1.05, 0.98, 0.95, 1.00, 1.12, 1.30, 1.38, 1.30, 1.10, 0.85, 0.68])
WEEKEND = np.array([0.65, 0.55, 0.50, 0.47, 0.47, 0.52, 0.68, 0.90, 1.15, 1.30, 1.35, 1.32,
                    1.30, 1.20, 1.08, 1.02, 1.02, 1.10, 1.25, 1.32, 1.28, 1.12, 0.92, 0.75])


def mean_flow_gpm(inp: Path, patterns: list[str]) -> float:
    """The model's mean demand of the junctions driven by ``patterns`` (GPM)."""
    wn = wntr.network.WaterNetworkModel(str(inp))
    tot = 0.0
    for j in wn.junction_name_list:
        for d in wn.get_node(j).demand_timeseries_list:
            if d.pattern_name in patterns and d.base_value > 0:
                tot += d.base_value * float(np.mean(wn.get_pattern(d.pattern_name).multipliers))
    return tot * M3S_TO_GPM


def history(mean_gpm: float, seed: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    days = pd.date_range("2026-09-01", periods=90, freq="D")
    rows = []
    noise = 0.0
    for i, day in enumerate(days):
        shape = WEEKEND if day.day_of_week >= 5 else WEEKDAY
        season = 1.06 - 0.12 * i / 89  # late-summer irrigation fading
        level = season * (1.0 + 0.04 * rng.standard_normal())  # day-to-day weather
        hours = list(range(24))
        if day == pd.Timestamp("2026-10-25"):  # Europe/Rome falls back: 02:00 twice
            hours = [0, 1, 2, 2, 3] + list(range(4, 24))
        for h in hours:
            noise = 0.6 * noise + 0.025 * rng.standard_normal()
            v = mean_gpm * level * shape[h] / shape.mean() * (1 + noise)
            rows.append((day + pd.Timedelta(hours=h), v))
    df = pd.DataFrame(rows, columns=["timestamp", "flow"])
    def at(s: str) -> pd.Series:
        return df["timestamp"] == pd.Timestamp(s)

    df = df[~at("2026-09-15 11:00")]  # a 1-hour gap: interpolated
    ts = df["timestamp"]
    df = df[~((ts >= pd.Timestamp("2026-10-07 09:00")) & (ts <= pd.Timestamp("2026-10-07 13:00")))]  # 5 h: day dropped
    df["flow"] = df["flow"].round(2).astype(object)
    df.loc[at("2026-09-22 16:00"), "flow"] = ""  # an empty value
    df.loc[at("2026-11-10 03:00"), "flow"] = -12.5  # a negative reading
    df.loc[at("2026-10-14 14:00"), "flow"] = round(8.0 * mean_gpm, 2)  # a spike
    dup = df[at("2026-11-03 09:00")]
    df = pd.concat([df, dup]).sort_values("timestamp", kind="stable")  # a duplicated row
    df["timestamp"] = df["timestamp"].dt.strftime("%Y-%m-%d %H:%M:%S")
    return df


def main() -> None:
    for folder, (inp, column, patterns, seed) in SITES.items():
        df = history(mean_flow_gpm(HERE / folder / inp, patterns), seed)
        df = df.rename(columns={"flow": column})
        out = HERE / folder / "history.csv"
        df.to_csv(out, index=False, lineterminator="\n")
        print(f"wrote {out} ({len(df)} rows)")


if __name__ == "__main__":
    main()
