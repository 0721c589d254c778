<nodes>
  <node id="n" x="0" y="50"/>
  <node id="e" x="50" y="0"/>
  <node id="s" x="0" y="-50"/>
  <node id="w" x="-50" y="0"/>
  <node id="p" x="500" y="0"/>
  <node id="q" x="560" y="0"/>
</nodes>
