<?xml version="1.0" encoding="UTF-8"?>
<!-- Four-arm cross with a traffic light at (0, 0); arms 150 m long. -->
<nodes>
    <node id="J" x="0.0" y="0.0" type="traffic_light" tl="J"/>
    <node id="W" x="-150.0" y="0.0" type="dead_end"/>
    <node id="E" x="150.0" y="0.0" type="dead_end"/>
    <node id="S" x="0.0" y="-150.0" type="dead_end"/>
    <node id="N" x="0.0" y="150.0" type="dead_end"/>
</nodes>
