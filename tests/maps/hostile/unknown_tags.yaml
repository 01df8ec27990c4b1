# Tags outside YAML's safe schema are refused, on values, mappings, lists and keys, never constructed.
x-object: !!python/object:os.system {}
x-apply: !!python/object/apply:os.system ["true"]
x-name: !!python/name:os.system
x-local: !custom 1
x-verbatim: !<tag:example.com,2024:thing> 2
x-misfit: !!int [1, 2]
x-keys: {!!python/str k: 1}
buses:
  plc: {kind: modbus_tcp, host: plc.local}
devices:
  press:
    bus: plc
    segments:
      press_state:
        direction: to_ros
        fields:
          pressure: {type: REAL, from: {input: 0}}
# expect: 2:11: x-object: unknown tag '!!python/object:os.system' (a map may use only YAML's standard tags: !!str, !!int, !!float, !!bool, !!null, !!timestamp, !!binary)
# expect: 3:10: x-apply: unknown tag '!!python/object/apply:os.system' (a map may use only YAML's standard tags: !!str, !!int, !!float, !!bool, !!null, !!timestamp, !!binary)
# expect: 4:9: x-name: unknown tag '!!python/name:os.system' (a map may use only YAML's standard tags: !!str, !!int, !!float, !!bool, !!null, !!timestamp, !!binary)
# expect: 5:10: x-local: unknown tag '!custom' (a map may use only YAML's standard tags: !!str, !!int, !!float, !!bool, !!null, !!timestamp, !!binary)
# expect: 6:13: x-verbatim: unknown tag 'tag:example.com,2024:thing' (a map may use only YAML's standard tags: !!str, !!int, !!float, !!bool, !!null, !!timestamp, !!binary)
# expect: 7:11: x-misfit: the tag '!!int' does not fit a list
# expect: 8:10: x-keys: unknown tag '!!python/str' (a map may use only YAML's standard tags: !!str, !!int, !!float, !!bool, !!null, !!timestamp, !!binary)
