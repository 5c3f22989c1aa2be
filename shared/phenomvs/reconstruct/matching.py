"""Pairs to match, chosen from the capture, then SIFT matching and geometric verification.

``ring`` pairs suit photos taken walking round the plant, one ring a group: each photo with its
``overlap`` successors in its own ring, cyclically (the last photos pair with the first: loop
closure), and with the photos at the same angle (the same fraction of the ring) in every other
ring. Its pairs grow linearly with the photos, exhaustive matching's quadratically.
"""

from __future__ import annotations

from pathlib import Path

from phenomvs.reconstruct.intake import IntakeResult


def ring_reach(n: int, overlap: int = 6) -> int:
    """How many successors each photo of a ring of ``n`` is paired with: ``overlap``, at most ``n / 6``
    (photos more than ~60 degrees apart round a ring rarely match), at least 2."""
    return max(2, min(overlap, round(n / 6), n - 1))


def ring_pairs(groups: list[list[str]], overlap: int = 6, cross: int = 2) -> list[tuple[str, str]]:
    """Unordered image pairs for ring captures.

    ``groups``: image names, each list one ring in capture order. Within a ring of n photos, i
    pairs with ``i+1 .. i+k`` modulo n, ``k = min(overlap, n / 6)`` (at least 2); across rings, photo i of a ring of n pairs with the
    ``2*cross + 1`` photos of the other ring (of m) nearest index ``i*m/n``. Sorted, no duplicates.
    """
    pairs: set[tuple[str, str]] = set()

    def add(a: str, b: str) -> None:
        if a != b:
            pairs.add((a, b) if a < b else (b, a))

    for ring in groups:
        n = len(ring)
        reach = ring_reach(n, overlap)
        for i in range(n):
            for k in range(1, reach + 1):
                add(ring[i], ring[(i + k) % n])
    for gi, ring_a in enumerate(groups):
        for ring_b in groups[gi + 1:]:
            n, m = len(ring_a), len(ring_b)
            for i in range(n):
                centre = round(i * m / n)
                for k in range(-cross, cross + 1):
                    add(ring_a[i], ring_b[(centre + k) % m])
    return sorted(pairs)


def closure_pairs(groups: list[list[str]], overlap: int = 6) -> list[tuple[str, str]]:
    """The pairs that close each ring: photo i with the photos up to ``k`` after it that lie past the
    ring's end (``(i + j) mod n`` wraps round), ``k`` = :func:`ring_reach`. Sorted, no duplicates.

    COLMAP's sequential pairing follows the name order only (its loop detection needs a vocabulary
    tree, a download), so a ring's last photos never meet its first: on the 30-photo twin the rings
    stayed open and the camera centres drifted 2.8 % of the ring radius.
    """
    pairs: set[tuple[str, str]] = set()
    for ring in groups:
        n = len(ring)
        reach = ring_reach(n, overlap)
        for i in range(max(0, n - reach), n):
            for j in range(1, reach + 1):
                if i + j >= n and ring[i] != ring[(i + j) % n]:
                    a, b = ring[i], ring[(i + j) % n]
                    pairs.add((a, b) if a < b else (b, a))
    return sorted(pairs)


def exhaustive_pairs(names: list[str]) -> list[tuple[str, str]]:
    names = sorted(names)
    return [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]


def choose_matcher(n_photos: int, matcher: str = "auto", exhaustive_max: int = 25) -> str:
    """``auto``: exhaustive for small sets (every pair is cheap and robust to any order), ring beyond."""
    if matcher != "auto":
        return matcher
    return "exhaustive" if n_photos <= exhaustive_max else "ring"


def match(intake: IntakeResult, database_path: Path, work_dir: Path, matcher: str = "auto",
          exhaustive_max: int = 25, overlap: int = 6, num_threads: int = -1, cancellation_token=None) -> dict:
    """Match the database's features over the chosen pairs; verified pairs go into the database.

    Returns ``{"matcher": name, "pairs": n pairs matched (-1: COLMAP's sequential pairing chose them),
    "verified_pairs": n}``, and for ``sequential`` the ``closure_pairs`` added to close the rings.
    """
    import pycolmap

    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    names = [p.name for p in intake.photos]
    chosen = choose_matcher(len(names), matcher, exhaustive_max)
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = num_threads
    device = pycolmap.Device.cpu
    groups = [[p.name for p in group] for group in intake.groups().values()]
    if chosen == "sequential":
        pairing = pycolmap.SequentialPairingOptions(overlap=overlap * 2, quadratic_overlap=True)
        pycolmap.match_sequential(database_path, matching_options=matching, pairing_options=pairing,
                                  device=device, cancellation_token=cancellation_token)
        pairs = closure_pairs(groups, overlap)  # then close the rings, which name order cannot
    elif chosen == "exhaustive":
        pairs = exhaustive_pairs(names)
    else:
        pairs = ring_pairs(groups, overlap)
    n_pairs = -1 if chosen == "sequential" else len(pairs)
    if pairs:
        pair_file = work_dir / "pairs.txt"
        pair_file.write_text("".join(f"{a} {b}\n" for a, b in pairs))
        pairing = pycolmap.ImportedPairingOptions()
        pairing.match_list_path = str(pair_file)
        pycolmap.match_image_pairs(database_path, matching_options=matching, pairing_options=pairing,
                                   device=device, cancellation_token=cancellation_token)
    with pycolmap.Database.open(database_path) as db:
        verified = db.num_verified_image_pairs()
    stats = {"matcher": chosen, "pairs": n_pairs, "verified_pairs": int(verified)}
    if chosen == "sequential":
        stats["closure_pairs"] = len(pairs)
    return stats
