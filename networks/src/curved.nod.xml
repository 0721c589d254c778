<?xml version="1.0" encoding="UTF-8"?>
<!-- Curved 3-lane road: 60 m straight, a 90-degree left arc of radius 150 m
     (centre of the reference line at (60, 150)), 100 m straight heading north. -->
<nodes>
    <node id="c0" x="0.0" y="0.0" type="dead_end"/>
    <node id="c1" x="60.0" y="0.0" type="priority"/>
    <node id="c2" x="210.0" y="150.0" type="priority"/>
    <node id="c3" x="210.0" y="250.0" type="dead_end"/>
</nodes>
