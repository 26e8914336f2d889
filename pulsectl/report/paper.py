"""The paper's numbers the report holds the model to (Tomas & Kache 2012), typed once.

:mod:`pulsectl.report.validation` and :mod:`pulsectl.report.paper_fit` both quote them; the
paper's data files (``scenarios/data/paper``) carry the same readings with their uncertainty.
"""

from __future__ import annotations

#: Fig. 6 of the paper: bridging below these gap areas.
PAPER_BRIDGING_M2 = {"A": 0.08, "B": 0.15}
#: NOT the paper's: a reading of Fig. 6's plotted points made for this project (the text gives no
#: point), m/s. Used only in §7 of the report, "If Fig. 6's points were 20-25 mm/s".
PAPER_FIG6_READING_M_S = (0.020, 0.025)
#: Fig. 6's velocity axis, which the text gives: v_st,gap from 0 to this, m/s.
PAPER_FIG6_AXIS_M_S = 0.03
#: b_min at rest by Eq. 6 as the paper states it: the annular gap (wedge) and the conical outlet, m.
PAPER_B_MIN_REST_M = {"wedge": 0.452, "cone": 0.903}
#: The measured operation times, s.
PAPER_T_OP_MEASURED_S = (20.0, 30.0)
#: The paper's model operation and idle times (the "30/60 s"), s.
PAPER_T_OP_S = 30.0
PAPER_T_IDLE_S = 60.0
#: The measured idle times, s.
PAPER_T_IDLE_MEASURED_S = (40.0, 80.0)
#: The paper's incipient times: "tenths of a second to seconds", s.
PAPER_T76_S = (0.1, 1.0)
#: The paper's own caveat on its model (section 3.2), quoted.
PAPER_FLOW_CAVEAT = "the fit between calculated and real mass flow rates should be improved"
