"""Names, units and meanings of what an exported controller exposes: the fields of its
state and parameter records, and the words no generated name may be.

Field names come from the controller's own tables: a gain is named by its key in the gain
file (``dtaas.control.gains.SCHEMA``), a design constant by the table below, a state entry by
its ``S_`` slot in ``dtaas.control.layout``. Values are SI, as the compiled law holds them.
"""

from __future__ import annotations

import re

from ..control import layout as L
from ..control.gains import SCHEMA

# design-model constants (``dtaas.control.design.pack_design``): name, unit, meaning
DESIGN = {
    L.DM_A1: ("area_cap", "m^2", "cap-side piston area"),
    L.DM_A2: ("area_rod", "m^2", "rod-side annulus area"),
    L.DM_N: ("area_ratio", "-", "area ratio n = A2/A1"),
    L.DM_M: ("gradient_ratio", "-", "valve flow-gradient ratio m"),
    L.DM_PS: ("supply_pressure", "Pa", "supply pressure"),
    L.DM_PT: ("tank_pressure", "Pa", "tank (return) pressure"),
    L.DM_KFLOW: ("flow_coefficient", "m^3/(s Pa^0.5)", "valve flow coefficient Cd w sqrt(2/rho) "
                 "at full opening"),
    L.DM_KVR: ("slope_lower", "1/V", "spool opening per volt below the lower breakpoint"),
    L.DM_KVS: ("slope_upper", "1/V", "spool opening per volt above the upper breakpoint"),
    L.DM_UVR: ("deadzone_lower", "V", "lower dead-zone breakpoint of the valve"),
    L.DM_UVS: ("deadzone_upper", "V", "upper dead-zone breakpoint of the valve"),
    L.DM_ULIM: ("command_limit", "V", "valve command range +-command_limit"),
    L.DM_CI: ("internal_leakage", "m^3/(s Pa)", "cross-piston leakage coefficient"),
    L.DM_L: ("stroke", "m", "cylinder stroke"),
    L.DM_G_FLOOR: ("margin_floor", "-", "floor of the design gain's pressure margin, share of "
                   "its no-load value"),
    L.DM_MASS: ("moved_mass", "kg", "mass a rod moves (load-pressure model)"),
    L.DM_BULK: ("bulk_modulus", "Pa", "oil bulk modulus (load-pressure model)"),
    L.DM_V01: ("dead_volume_cap", "m^3", "cap-side dead volume (load-pressure model)"),
    L.DM_V02: ("dead_volume_rod", "m^3", "rod-side dead volume (load-pressure model)"),
    L.DM_VISCOUS: ("viscous_friction", "N s/m", "viscous friction (load-pressure model)"),
}
PRESSURE_RANGE = ("pressure_range", "Pa", "pressure sensor range; a reading beyond +-1 % of "
                  "it is out of range")
SAMPLES_SUFFIX = "_samples"        # a gain the file gives in seconds, held as a sample count

# state entries: slot -> name; the RBF arrays are records of their own size
STATE_ARRAYS = {L.S_CENTRES: ("centres", L.RBF_MAX_NODES * L.RBF_DIM),
                L.S_WEIGHTS: ("weights", L.RBF_MAX_NODES)}
STATE_ALWAYS = (L.S_FAULT, L.S_FAULT_CODE, L.S_NODES)   # read by every wrapper (FMU outputs)


def state_names() -> dict[int, str]:
    """Scalar state slots -> field names (``S_LAST_X`` -> ``last_x``)."""
    return {getattr(L, k): k[2:].lower() for k in dir(L)
            if k.startswith("S_") and getattr(L, k) not in STATE_ARRAYS}


_TO_SI_UNIT = {"mm": "m", "kN": "N", "MPa": "Pa"}    # the gain files' units the exports convert
_FILE_UNIT = re.compile(rf"\b({'|'.join(_TO_SI_UNIT)})\b")


def si_unit(unit: str) -> str:
    """A gain file's unit in SI, as the exported values are (``V/mm`` -> ``V/m``, ``kN/m`` ->
    ``N/m``, ``V/MPa`` -> ``V/Pa``)."""
    return _FILE_UNIT.sub(lambda m: _TO_SI_UNIT[m.group(1)], unit)


def gain_fields(controller: str) -> dict[int, tuple[str, str, str]]:
    """Gain slots of one controller -> (field name, SI unit, meaning)."""
    out = {L.G_P_MAX: PRESSURE_RANGE}
    for section in ("safety", controller):
        for key, spec in SCHEMA[section].items():
            if spec.to_si == "samples":
                name, unit = key.removesuffix("_time") + SAMPLES_SUFFIX, "samples"
            else:
                name, unit = key, si_unit(spec.unit)
            doc = spec.doc + (" (1 = on, 0 = off)" if spec.boolean else "")
            out[spec.slot] = (name, unit, doc)
    return out


# kernel names that are reserved words in a target language, and what the exports call them
RENAMED = {"dt": "sample_time"}     # DT is DATE_AND_TIME in Structured Text

# Words no generated identifier may be (compared case-insensitively, as Structured Text
# does): IEC 61131-3 keywords and standard functions, the CODESYS / TwinCAT and TIA Portal
# extensions, and C99 keywords and the math.h names the C uses.
RESERVED = frozenset(w.upper() for w in """
ABS ACOS ACTION ADD AND AND_THEN ANY ANY_BIT ANY_DATE ANY_INT ANY_NUM ANY_REAL ARRAY ASIN AT
ATAN ATAN2 BOOL BY BYTE CASE CHAR CLASS CONCAT CONFIGURATION CONSTANT CONTINUE COS CTD CTU
CTUD DATE DATE_AND_TIME DELETE DINT DIV DO DT DWORD ELSE ELSIF END END_ACTION END_CASE
END_CLASS END_CONFIGURATION END_FOR END_FUNCTION END_FUNCTION_BLOCK END_IF END_INTERFACE
END_METHOD END_PROGRAM END_PROPERTY END_REGION END_REPEAT END_RESOURCE END_STEP END_STRUCT
END_TRANSITION END_TYPE END_UNION END_VAR END_WHILE EN ENO EQ EXIT EXP EXPT EXTENDS F_EDGE
F_TRIG FALSE FINAL FIND FOR FROM FUNCTION FUNCTION_BLOCK GE GT IF IMPLEMENTS INITIAL_STEP
INSERT INT INTERFACE INTERNAL INTERVAL LD LDATE LDT LE LEFT LEN LIMIT LINT LN LOG LREAL LT
LTIME LTOD LWORD MAX METHOD MID MIN MOD MOVE MUL MUX NE NON_RETAIN NOT NULL OF ON OR OR_ELSE
OVERLAP OVERRIDE POINTER PRIORITY PRIVATE PROGRAM PROPERTY PROTECTED PUBLIC R_EDGE R_TRIG
READ_ONLY READ_WRITE REAL REF REF_TO REFERENCE REGION REPEAT REPLACE RESOURCE RETAIN RETURN
RIGHT ROL ROR RS S1 SEL SHL SHR SIN SINGLE SINT SIZEOF SQRT SR STEP STRING STRUCT SUB SUPER
TAN TASK THEN THIS TIME TIME_OF_DAY TO TOD TOF TON TP TRANSITION TRUE TRUNC TYPE UDINT UINT
ULINT UNION UNTIL USINT VAR VAR_ACCESS VAR_CONFIG VAR_EXTERNAL VAR_GLOBAL VAR_IN_OUT VAR_INPUT
VAR_INST VAR_OUTPUT VAR_STAT VAR_TEMP VERSION WCHAR WHILE WITH WORD WSTRING XOR
BEGIN BLOCK_DB DATA_BLOCK END_DATA_BLOCK ORGANIZATION_BLOCK END_ORGANIZATION_BLOCK GOTO NIL
VOID DB FB FC OB UDT OK PEEK POKE RUNTIME IS_VALID IS_INVALID NORM_X SCALE_X ROUND CEIL
FLOOR FRAC SWAP __NEW __DELETE __ISVALIDREF __QUERYINTERFACE __QUERYPOINTER __TRY __CATCH
AUTO BREAK CONST DEFAULT DOUBLE ENUM EXTERN FLOAT GOTO INLINE LONG REGISTER RESTRICT SHORT
SIGNED STATIC SWITCH TYPEDEF UNSIGNED VOLATILE _BOOL _COMPLEX _IMAGINARY
FABS FMIN FMAX POW ISFINITE INFINITY NAN HUGE_VAL MAIN
""".split())
