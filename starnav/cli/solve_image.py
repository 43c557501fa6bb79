"""`starnav solve-image IMAGE --fov DEG`: lost-in-space attitude of one photograph of the sky.

The work is :func:`starnav.solve.image.solve_file`; this module is its command line.  Prints one
line; exit status 0 solved, 1 the solve failed (the status says why), 2 a usage error or an
unreadable file (one line on stderr).  Nothing heavier than click is imported until the command
runs, so ``--help`` is quick.
"""

from __future__ import annotations

import click

from starnav.oneline import OneLineCommand, OneLineError

FOV_RANGE_HELP = "10 to 70"
"""``--fov``'s range as its help states it: :data:`starnav.solve.tracker.FOV_MIN` to ``FOV_MAX``, which the
help does not import (numpy); tests/test_solve_image.py checks that the two agree."""


@click.command("solve-image", cls=OneLineCommand, context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("image", metavar="IMAGE")
@click.option("--fov", type=float, required=True, metavar="DEG",
              help=f"horizontal field of view in degrees, {FOV_RANGE_HELP}, known to 5%")
@click.option("--catalog", default=None, metavar="PATH",
              help="star catalogue (default: the bundled Hipparcos 2 tables, Hp <= 6.5 and Hp <= 8)")
@click.option("--mag-limit", type=float, default=None,
              help="faintest catalogue magnitude used (default: Hp 8 for fields narrower than ~16.6 deg, "
                   "else 6.5; 6.5 with --catalog)")
@click.option("--json", "json_path", default=None, metavar="PATH", help="also write the result as JSON")
@click.option("--max-stars", type=int, default=60, help="brightest detections used (default 60)")
@click.option("--psf-sigma", type=float, default=1.2, help="matched-filter width in px (default 1.2)")
@click.option("--epoch", type=float, default=None, metavar="YEAR",
              help="the frame's date as a Julian year (e.g. 2024.5): stars are moved there from J2000.0 "
                   "by their proper motions (default: J2000.0 positions)")
@click.option("--distortion/--no-distortion", default=True, help="fit radial distortion k1 (default on)")
@click.pass_context
def solve_image(ctx: click.Context, image: str, fov: float, catalog: str | None, mag_limit: float | None, json_path: str | None,
                max_stars: int, psf_sigma: float, epoch: float | None, distortion: bool) -> None:
    """Lost-in-space attitude of one photograph of the sky: boresight RA/Dec (ICRS), roll (north counter-clockwise
    from image up), refined field of view.

    IMAGE: PNG (8/16-bit), TIFF or FITS image.
    """
    from catalogs import CatalogError
    from starnav.solve.image import ImageError, UsageError, solve_file

    try:
        sol = solve_file(image, fov, catalog=catalog, mag_limit=mag_limit, json_path=json_path, max_stars=max_stars,
                         psf_sigma=psf_sigma, epoch=epoch, distortion=distortion, log=click.echo)
    except (UsageError, ImageError, CatalogError, ValueError) as exc:
        raise OneLineError(ctx.command_path, str(exc)) from None
    ctx.exit(0 if sol.solved else 1)
