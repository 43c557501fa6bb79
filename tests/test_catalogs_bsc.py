"""Yale BSC5 readers (binary, VizieR V/50 ASCII, xplanet text) on fixtures written here, and bad files."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from catalogs import DEFAULT_BV, FAR_DISTANCE_PC, CatalogError, detect_format, load_catalog
from catalogs.bsc import bv_from_spectral_type, read_xplanet_bsc

# Real BSC5 entries (J2000): HR, RA (h, m, s), Dec (sign, d, m, s), V, B-V, SpType,
# pmRA, pmDE (arcsec/yr), parallax (arcsec), HD, SAO, name, HIP.
STARS = [
    (2491, (6, 45, 8.9), ("-", 16, 42, 58), -1.46, 0.00, "A1Vm", -0.553, -1.205, 0.375, 48915, 151881, "Sirius", 32349),
    (7001, (18, 36, 56.3), ("+", 38, 47, 1), 0.03, 0.00, "A0Va", 0.201, 0.287, 0.123, 172167, 67174, "Vega", 91262),
    (424, (2, 31, 48.7), ("+", 89, 15, 51), 2.02, 0.60, "F7:Ib-IIv SB", 0.038, -0.015, 0.007, 8890, 308, "Polaris", 11767),
    (2326, (6, 23, 57.1), ("-", 52, 41, 45), -0.72, 0.15, "F0II", 0.019, 0.020, 0.028, 45348, 234480, "Canopus", 30438),
    (2061, (5, 55, 10.3), ("+", 7, 24, 25), 0.50, 1.85, "M1-2Ia-Iab", 0.027, 0.011, 0.005, 39801, 113271, "Betelgeuse", 27989),
]
DELETED_HR = 92  # one of the 14 deleted (non-stellar) BSC5 entries: RA = Dec = 0


def _ra_rad(ra) -> float:
    return np.radians(15.0 * (ra[0] + ra[1] / 60 + ra[2] / 3600))


def _dec_rad(dec) -> float:
    return (-1 if dec[0] == "-" else 1) * np.radians(dec[1] + dec[2] / 60 + dec[3] / 3600)


EXPECTED_RA = np.array([_ra_rad(s[1]) for s in STARS])
EXPECTED_DEC = np.array([_dec_rad(s[2]) for s in STARS])
EXPECTED_MAG = np.array([s[3] for s in STARS])


def _put(buf: list[str], first: int, text: str) -> None:
    """Write ``text`` into a fixed-width record at 1-based byte ``first``."""
    buf[first - 1:first - 1 + len(text)] = list(text)


def _v50_line(star) -> str:
    hr, ra, dec, v, bv, sp, pmra, pmde, plx, hd, sao, name, _ = star
    buf = [" "] * 197
    _put(buf, 1, f"{hr:4d}")
    _put(buf, 26, f"{hd:6d}")
    _put(buf, 32, f"{sao:6d}")
    _put(buf, 76, f"{ra[0]:02d}{ra[1]:02d}{ra[2]:04.1f}")
    _put(buf, 84, f"{dec[0]}{dec[1]:02d}{dec[2]:02d}{dec[3]:02d}")
    _put(buf, 103, f"{v:5.2f}")
    _put(buf, 110, f"{bv:+5.2f}")
    _put(buf, 128, f"{sp:<20s}")
    _put(buf, 149, f"{pmra:+6.3f}{pmde:+6.3f}")
    _put(buf, 162, f"{plx:+.3f}".replace("+0.", "+."))
    return "".join(buf)


def _write_v50(path: Path) -> Path:
    lines = [_v50_line(s) for s in STARS]
    lines.insert(2, f"{DELETED_HR:4d}          BD+44    89" + " " * 172)  # deleted: blank coordinates
    path.write_text("\n".join(lines) + "\n", encoding="ascii")
    return path


def _write_bsc5_binary(path: Path, starn_sign: int = -1) -> Path:
    records = []
    for hr, ra, dec, v, _bv, sp, pmra, pmde, *_ in STARS:
        arcsec = np.radians(1 / 3600)
        records.append(struct.pack("<fdd2shff", float(hr), _ra_rad(ra), _dec_rad(dec), sp[:2].encode(),
                                   int(round(v * 100)), pmra * arcsec, pmde * arcsec))
    records.insert(1, struct.pack("<fdd2shff", float(DELETED_HR), 0.0, 0.0, b"  ", 0, 0.0, 0.0))
    header = struct.pack("<7i", 0, 1, starn_sign * len(records), 1, 1, 1, 32)
    path.write_bytes(header + b"".join(records))
    return path


def _write_xplanet(path: Path, hours: bool = True) -> Path:
    lines = ["# Dec RA Mag Name BSN HD SAO (test fixture)"]
    for hr, ra, dec, v, _bv, _sp, _pmra, _pmde, _plx, hd, sao, name, _ in STARS:
        ra_val = np.degrees(_ra_rad(ra)) / (15.0 if hours else 1.0)
        lines.append(f'{np.degrees(_dec_rad(dec)):9.4f} {ra_val:11.6f} {v:5.2f} "{name}" {hr} {hd} {sao}')
    lines.insert(3, f'   0.0000    0.0000  0.00 "deleted" {DELETED_HR} 0 0')
    path.write_text("\n".join(lines) + "\n", encoding="ascii")
    return path


def _check_positions(table, tol_arcsec: float) -> None:
    assert list(table.ident) == [s[0] for s in STARS]  # file order kept, deleted entry gone
    by_hr = {int(h): i for i, h in enumerate(table.ident)}
    idx = [by_hr[s[0]] for s in STARS]
    dra = (table.ra_rad[idx] - EXPECTED_RA) * np.cos(EXPECTED_DEC)
    ddec = table.dec_rad[idx] - EXPECTED_DEC
    assert np.all(np.degrees(np.hypot(dra, ddec)) * 3600 < tol_arcsec)
    np.testing.assert_allclose(table.mag[idx], EXPECTED_MAG, atol=1e-6)
    assert DELETED_HR not in by_hr
    assert table.mag_system == "V" and table.name == "bsc5"
    np.testing.assert_allclose(table.rgb[idx] @ np.array([0.2126, 0.7152, 0.0722]), 1.0, atol=1e-9)


def test_v50_ascii(tmp_path: Path) -> None:
    path = _write_v50(tmp_path / "catalog")
    assert detect_format(path) == "bsc5-v50"
    table = load_catalog(path, mag_limit=9.0)
    assert len(table) == len(STARS)
    _check_positions(table, 1e-6)
    idx = [list(table.ident).index(s[0]) for s in STARS]
    np.testing.assert_allclose(table.bv[idx], [s[4] for s in STARS], atol=1e-9)
    np.testing.assert_allclose(table.parallax_mas[idx], [s[8] * 1000 for s in STARS], atol=1e-9)
    np.testing.assert_allclose(table.distance_pc[idx], [1.0 / s[8] for s in STARS], rtol=1e-9)
    assert not table.distance_flagged.any()
    betelgeuse = table.rgb[idx[4]]
    assert betelgeuse[0] > betelgeuse[1] > betelgeuse[2]


def test_v50_positions_agree_with_hipparcos(tmp_path: Path) -> None:
    bsc = load_catalog(_write_v50(tmp_path / "catalog"))
    hip = load_catalog()
    for hr, *_, hip_no in STARS:
        i, j = list(bsc.ident).index(hr), int(np.flatnonzero(hip.ident == hip_no)[0])
        a = np.array([np.cos(bsc.dec_rad[i]) * np.cos(bsc.ra_rad[i]), np.cos(bsc.dec_rad[i]) * np.sin(bsc.ra_rad[i]),
                      np.sin(bsc.dec_rad[i])])
        b = np.array([np.cos(hip.dec_rad[j]) * np.cos(hip.ra_rad[j]), np.cos(hip.dec_rad[j]) * np.sin(hip.ra_rad[j]),
                      np.sin(hip.dec_rad[j])])
        assert np.degrees(np.arccos(min(1.0, a @ b))) * 3600 < 2.0, hr


def test_v50_mag_limit(tmp_path: Path) -> None:
    table = load_catalog(_write_v50(tmp_path / "catalog"), mag_limit=0.1)
    assert sorted(table.ident) == [2326, 2491, 7001]


def test_bsc5_binary(tmp_path: Path) -> None:
    path = _write_bsc5_binary(tmp_path / "BSC5")
    assert detect_format(path) == "bsc5-binary"
    table = load_catalog(path)
    assert len(table) == len(STARS)
    _check_positions(table, 1e-6)
    idx = [list(table.ident).index(s[0]) for s in STARS]
    # No B-V in the binary format: estimated from the spectral class.
    np.testing.assert_allclose(table.bv[idx], [0.03, 0.00, 0.496, 0.30, 1.44], atol=1e-9)
    assert table.distance_flagged.all() and np.all(table.distance_pc == FAR_DISTANCE_PC)


def test_bsc5_binary_big_endian(tmp_path: Path) -> None:
    little = _write_bsc5_binary(tmp_path / "BSC5").read_bytes()
    header = struct.unpack("<7i", little[:28])
    recs = [struct.unpack("<fdd2shff", little[28 + 32 * k:60 + 32 * k]) for k in range((len(little) - 28) // 32)]
    big = struct.pack(">7i", *header) + b"".join(struct.pack(">fdd2shff", *r) for r in recs)
    path = tmp_path / "BSC5be"
    path.write_bytes(big)
    _check_positions(load_catalog(path), 1e-6)


def test_bsc5_binary_b1950_is_refused(tmp_path: Path) -> None:
    path = _write_bsc5_binary(tmp_path / "BSC5_1950", starn_sign=+1)
    with pytest.raises(CatalogError, match="BSC5_1950.*B1950"):
        load_catalog(path)


def test_spectral_type_colours() -> None:
    assert bv_from_spectral_type("A0") == 0.0
    assert bv_from_spectral_type("G2") == pytest.approx(0.626)
    assert bv_from_spectral_type("K5") == pytest.approx(1.105)
    assert bv_from_spectral_type("C5") == DEFAULT_BV
    assert bv_from_spectral_type("  ") == DEFAULT_BV


def test_xplanet(tmp_path: Path) -> None:
    path = _write_xplanet(tmp_path / "BSC")
    assert detect_format(path) == "xplanet-bsc"
    table = load_catalog(path)
    assert len(table) == len(STARS)
    _check_positions(table, 0.4)  # Dec has 4 decimals of a degree
    assert np.all(table.bv == DEFAULT_BV)
    assert table.meta["ra_unit"] == "h"


def test_xplanet_degrees_override(tmp_path: Path) -> None:
    path = _write_xplanet(tmp_path / "BSC_deg", hours=False)
    table = read_xplanet_bsc(path, ra_unit="deg")
    _check_positions(table, 0.4)
    assert table.meta["ra_unit"] == "deg"
    # Read with xplanet's documented unit (hours), the degree values are out of range: an error, not a guess.
    with pytest.raises(CatalogError, match=r"BSC_deg: line 2: field RA: 101\.287 h outside 0\.\.<24"):
        load_catalog(path)
    with pytest.raises(ValueError, match="ra_unit"):
        read_xplanet_bsc(path, ra_unit="rad")


def test_xplanet_short_extract_is_hours(tmp_path: Path) -> None:
    """The issue's case: a few lines of xplanet's BSC (RA in hours) put Sirius at RA 101.29 deg, not 6.75."""
    path = tmp_path / "BSC_extract"
    path.write_text('-16.7161  6.7525 -1.46 "Sirius" 2491 48915 151881\n'
                    ' 38.7836 18.6156  0.03 "Vega" 7001 172167 67174\n')
    table = load_catalog(path)
    assert table.meta["ra_unit"] == "h" and list(table.ident) == [2491, 7001]
    np.testing.assert_allclose(np.degrees(table.ra_rad), [6.7525 * 15, 18.6156 * 15], atol=1e-9)
    np.testing.assert_allclose(np.degrees(table.dec_rad), [-16.7161, 38.7836], atol=1e-9)
    np.testing.assert_allclose(table.mag, [-1.46, 0.03])


def test_xplanet_old_column_order_is_refused(tmp_path: Path) -> None:
    """xplanet 1.0.0/1.0.1 star maps were 'Mag RA Dec'; read as 'Dec RA Mag' the magnitude is out of range."""
    path = tmp_path / "BSC_100"
    path.write_text("-1.46       6.75247222     -16.71611111\n-0.72       6.39919444     -52.69583333\n")
    with pytest.raises(CatalogError, match=r"BSC_100: line 1: field Mag: -16\.7161 outside -2\.\.16"):
        load_catalog(path)


@pytest.mark.parametrize("content", [
    b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 3,
    b"hello, this is not a star catalogue\njust some words\n",
    b"",
    b"# starnav star table v1\nhip,ra_deg\n1,2\n",
])
def test_garbage_file(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "garbage_catalogue.bin"
    path.write_bytes(content)
    with pytest.raises(CatalogError) as err:
        load_catalog(path)
    assert "garbage_catalogue.bin" in str(err.value) and "\n" not in str(err.value)


def test_truncated_binary(tmp_path: Path) -> None:
    path = tmp_path / "BSC5_cut"
    path.write_bytes(_write_bsc5_binary(tmp_path / "full").read_bytes()[:-5])
    assert detect_format(path) == "bsc5-binary"  # recognised by its header, so the error can say what is missing
    with pytest.raises(CatalogError, match=r"BSC5_cut: record 6 of 6: cut short: header STARN says 6 records"):
        load_catalog(path)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "no_such_catalogue.dat"
    with pytest.raises(CatalogError, match="no_such_catalogue.dat"):
        load_catalog(path)


def test_directory_is_refused(tmp_path: Path) -> None:
    with pytest.raises(CatalogError, match=str(tmp_path.name)):
        load_catalog(tmp_path)
