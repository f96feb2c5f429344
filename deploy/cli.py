def main() -> None:
    raise SystemExit("zenav: under construction")
