# nothing but a comment
# expect: 1:1: the map is empty (it needs buses: and devices:)
