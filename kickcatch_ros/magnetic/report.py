"""Tables of transition results, for the tour client and the demo (no rclpy)."""
from __future__ import annotations


def tour_table(rows: list[dict]) -> str:
    """One line per transition: kick, T_f, int i^T i dt, max |i|, error, settle, rest current."""
    head = (f"{'transition':<14}{'kick V':>8}{'T_f ms':>9}{'∫iᵀi dt A²s':>14}{'max|i| mA':>11}"
            f"{'error µm':>10}{'settle ms':>11}{'rest |i| µA':>13}  ok")
    lines = [head]
    for r in rows:
        if "t_final_s" not in r:
            lines.append(f"{r['transition']:<14}  {r['message']}")
            continue
        lines.append(f"{r['transition']:<14}{r['kick_voltage_v']:8.1f}{r['t_final_s'] * 1e3:9.2f}"
                     f"{r['current_integral_a2s']:14.3e}{r['max_current_a'] * 1e3:11.3f}"
                     f"{r['final_error_m'] * 1e6:10.2f}{r['settle_time_s'] * 1e3:11.1f}"
                     f"{r['rest_current_max_a'] * 1e6:13.1f}  {'yes' if r['success'] else 'NO'}")
    return "\n".join(lines)
