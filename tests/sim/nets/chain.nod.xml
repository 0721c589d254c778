<nodes>
  <node id="a" x="0" y="0"/>
  <node id="b" x="100" y="0"/>
  <node id="c" x="100.6" y="0"/>
  <node id="d" x="102" y="0"/>
  <node id="e" x="200" y="0"/>
  <node id="f" x="300" y="40"/>
  <node id="g" x="300" y="-60"/>
</nodes>
