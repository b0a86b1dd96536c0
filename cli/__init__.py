"""pneurob.cli"""
