"""web: the site from above and each wearer's view, in a browser, served by ARCAS itself."""
